// The robot as the navigator sees it (ARCHITECTURE.md, runtime modes): the newest camera frame and
// pose on the link's clock, waypoints to follow (or a velocity to drive by hand), stop. Implemented by the embedded simulator
// (server/sim_robot) and by the DDS link to a G1 or to `relnwm sim serve-dds` (robot/dds/dds_link).
// Every method may be called from any thread.
#pragma once

#include <memory>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "engine/se2.hpp"
#include "robot/frame.hpp"
#include "robot/waypoint_follower.hpp"

namespace relnwm::robot {

class RobotLink {
 public:
  virtual ~RobotLink() = default;
  virtual void start() = 0;
  /// Halts the robot (and waits for it to be told), then stops every thread of the link.
  virtual void stop() = 0;

  virtual std::shared_ptr<const StampedFrame> latest_frame() const = 0;
  /// The newest pose (odometry frame) and its stamp.
  virtual std::optional<std::pair<engine::Pose2, double>> latest_pose() const = 0;
  /// The newest range scan (robot frame, the link's clock); null where the link has none.
  virtual std::shared_ptr<const Scan> latest_scan() const { return nullptr; }

  /// Follow these waypoints (odometry frame, the link's clock) from now on.
  virtual void follow(std::vector<Waypoint> waypoints) = 0;
  /// Stand still now, until the next follow(). Never blocks for long (the e-stop calls it).
  virtual void halt() = 0;
  /// Driving by hand: velocity `v` in the robot frame (x forward, y left, ω counter-clockwise),
  /// within the motion layer's limits, for at most `hold_s` unless renewed (the dead-man, kept by
  /// the link itself); a zero `v` stops now. Replaces the waypoints; follow() and halt() end it.
  /// Ignored while the link's e-stop is latched; throws relnwm::Error where the link cannot drive
  /// by velocity (the DDS link with only a local planner's /way_point to talk to).
  virtual void drive(const Velocity& v, double hold_s) = 0;
  /// The e-stop: halt, and whatever more the link is configured to do (the G1: Damp). A link that
  /// latches it ignores follow() until release_estop(); no start lifts it.
  virtual void estop() { halt(); }
  /// The operator's explicit release of the e-stop (after the navigator's).
  virtual void release_estop() {}
  /// Before navigation starts: make the robot able to move (the G1: its walk mode). Throws
  /// relnwm::Error saying why it cannot.
  virtual void prepare_motion() {}

  /// "" while the link is healthy; else why the robot cannot be driven ("odometry: none for
  /// 0.62 s on rt/odommodestate"). The navigator stops and reports a fault while it is not "".
  virtual std::string fault() const { return {}; }
  /// What the state API shows about the link: {"kind": ..., ...}.
  virtual nlohmann::json describe() const = 0;
  /// Contacts with the world so far (the simulator); 0 where unknown.
  virtual int collisions() const { return 0; }
};

}  // namespace relnwm::robot

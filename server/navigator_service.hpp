// The navigator on its own thread (ARCHITECTURE.md: the navigator is the only writer of
// navigation state). It pulls the newest camera frame and pose from the robot link, runs the
// commands other threads posted, ticks the Navigator (which encodes frames) and hands its
// waypoints to the robot. Plans are computed on a worker thread (ThreadPlanExecutor), so neither
// perception nor commands wait for a plan.
//
//   NavigatorService svc(config, encoder, model, robot);
//   svc.start();
//   svc.call([](Navigator& n, double now) { n.start(now); });   // blocks until run; rethrows
//   NavigatorStatus s = svc.status();                         // a copy, any thread
//   svc.drive({0.3, 0, 0}, 0.3);                              // by hand, renewed within 0.3 s
#pragma once

#include <atomic>
#include <chrono>
#include <deque>
#include <functional>
#include <memory>
#include <future>
#include <mutex>
#include <thread>

#include "robot/robot_link.hpp"
#include "server/navigator.hpp"

namespace relnwm::server {

/// NavigatorService::call gave up waiting: the command was withdrawn and will not run.
class NavigatorTimeout : public Error {
 public:
  using Error::Error;
};

class NavigatorService {
 public:
  using Command = std::function<void(Navigator&, double now)>;
  /// Called on the navigator thread after every tick that produced a new plan, changed the status
  /// or made transitions (`events`, oldest first): the streams' and the metrics' hook.
  using Listener = std::function<void(const NavigatorStatus&, const std::shared_ptr<const PlanRecord>&,
                                      const std::vector<NavEvent>& events)>;

  /// `lane` (may be null): the plans' rollouts take turns on it with other multi-threaded work.
  NavigatorService(NavigatorConfig config, const engine::VitEncoder& encoder, const engine::WorldModel& model,
                   robot::RobotLink& robot, std::chrono::steady_clock::time_point epoch, double tick_hz = 20.0,
                   ComputeLane* lane = nullptr, std::optional<Recognizer> recognizer = std::nullopt);
  ~NavigatorService();
  NavigatorService(const NavigatorService&) = delete;
  NavigatorService& operator=(const NavigatorService&) = delete;

  void start();
  /// Halts the robot at once (no tick follows a plan after it), then stops the thread.
  void stop();

  /// Runs `command` on the navigator thread before its next tick and waits for it; an exception
  /// it throws (relnwm::Error: a refused command) is rethrown here. Waits at most `timeout`: then
  /// the command is withdrawn (it will not run late) and NavigatorTimeout says so.
  void call(const Command& command, std::chrono::milliseconds timeout = std::chrono::seconds(10));
  /// The e-stop: latches at once (without waiting for a plan in progress: the robot is stopped
  /// from this thread through RobotLink::estop, the navigator latches at its next tick).
  void estop();

  /// Ends navigation as a fault with `reason` (another thread's fault, server/fault barriers): the
  /// robot is halted at once from this thread, the navigator enters fault at its next tick.
  void fault(const std::string& reason);

  /// Driving by hand (teleoperation): `v` in the robot frame for at most `hold_s` unless renewed
  /// (the dead-man: this thread's tick halts the robot when it lapses, and the link stops on its
  /// own at the same deadline). Navigating pauses ("paused: driving by hand") and no plan moves the
  /// robot while driving. A zero `v` stops now and ends driving. Refused (relnwm::Error, saying why)
  /// while an e-stop is latched or pending, a fault is pending, the link reports a fault, or the
  /// service is stopping; the link's own refusal (RobotLink::drive) is rethrown.
  void drive(const robot::Velocity& v, double hold_s);
  /// Ends driving now, halting the robot; false when it was not driving.
  bool stop_driving(const std::string& why);
  struct DriveStatus {
    bool active = false;
    robot::Velocity velocity;  // the last command (as given; the link clamps it)
    double since = 0;          // when this drive began (seconds since the epoch)
    std::string ended;         // why the last drive ended ("" while driving or never)
  };
  DriveStatus drive_status() const;

  NavigatorStatus status() const;
  std::shared_ptr<const PlanRecord> last_plan() const;
  void set_listener(Listener listener);

 private:
  struct Seen {
    double frame = -1, pose = -1, scan = -1;  // stamps of the last frame, pose and scan fed to the navigator
  };
  void loop();
  void step(Seen& seen);  // one tick; loop() runs it under the exception barrier
  Navigator nav_;
  robot::RobotLink& robot_;
  std::chrono::steady_clock::time_point epoch_;
  double tick_hz_;
  std::thread thread_;
  std::atomic<bool> running_{false};
  std::atomic<bool> estop_pending_{false};
  std::atomic<bool> fault_pending_{false};
  std::atomic<bool> halted_{false};  // stop() has begun
  mutable std::mutex motion_mu_;  // estop() and the loop's check-then-follow: an e-stop is never overtaken; guards drive_
  DriveStatus drive_;
  double drive_until_ = 0, drive_hold_s_ = 0;
  void end_drive_locked(const std::string& why);  // under motion_mu_
  std::mutex mu_;  // guards the queue and the listener
  struct Queued {
    Command command;
    std::promise<void> done;
    std::shared_ptr<std::atomic<bool>> claimed;  // set by the navigator (runs it) or the caller (withdrawn); null: no caller waits
  };
  std::deque<Queued> queue_;
  Listener listener_;
  NavigatorStatus notified_;  // the loop thread's last report to the listener
  std::shared_ptr<const PlanRecord> notified_plan_;
  mutable std::mutex snap_mu_;
  NavigatorStatus status_;
  std::shared_ptr<const PlanRecord> plan_;
};

}  // namespace relnwm::server

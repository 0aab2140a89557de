// The simulator's configuration checks, in relnwm_robot so that a build without MuJoCo can still
// read and check a serve config that has a `sim` section (robot/sim/simulator.hpp, world.hpp).
#include "engine/core/error.hpp"
#include "robot/sim/simulator.hpp"
#include "robot/sim/world.hpp"

namespace relnwm::robot::sim {

void WorldConfig::validate() const {
  if (!(wall_height >= 2.0 && wall_height <= 10.0)) throw Error("wall_height: must be in [2, 10] m");
  if (!(wall_thickness >= 0.04 && wall_thickness <= 1.0)) throw Error("wall_thickness: must be in [0.04, 1] m");
  if (!(min_door_width >= 0.6) || !(max_door_width >= min_door_width) || max_door_width > 2.0)
    throw Error("min_door_width, max_door_width: need 0.6 <= min <= max <= 2 m");
  if (max_furniture_per_room < 0 || max_furniture_per_room > 20) throw Error("max_furniture_per_room: must be in [0, 20]");
  if (landmarks_per_room < 0 || landmarks_per_room > 20) throw Error("landmarks_per_room: must be in [0, 20]");
  if (!(grid_resolution >= 0.01 && grid_resolution <= 0.5)) throw Error("grid_resolution: must be in [0.01, 0.5] m");
  if (texture_size < 8 || texture_size > 1024) throw Error("texture_size: must be in [8, 1024]");
}

void RobotConfig::validate() const {
  if (!(radius > 0.05 && radius < 2)) throw Error("radius: must be in (0.05, 2) m");
  if (!(body_height > 2 * radius && body_height < 3)) throw Error("body_height: must be in (2 radius, 3) m");
  if (!(mass > 0)) throw Error("mass: must be > 0");
  for (double v : {max_forward_mps, max_backward_mps, max_lateral_mps, max_yaw_rate_rps})
    if (!(v >= 0 && v <= 10)) throw Error("speed limits: must be in [0, 10]");
  if (!(max_linear_accel > 0) || !(max_yaw_accel > 0)) throw Error("acceleration limits: must be > 0");
}

void CameraConfig::validate() const {
  if (!(height > 0 && height < 3)) throw Error("height: must be in (0, 3) m");
  if (!(pitch_deg > -80 && pitch_deg < 80)) throw Error("pitch_deg: must be in (-80, 80)");
  if (!(hfov_deg > 10 && hfov_deg < 170)) throw Error("hfov_deg: must be in (10, 170)");
  if (width < 8 || height_px < 8 || width > 4096 || height_px > 4096) throw Error("width, height_px: must be in [8, 4096]");
  if (samples < 0 || samples > 16) throw Error("samples: must be in [0, 16]");
}

void SimConfig::validate() const {
  world.validate();
  robot.validate();
  camera.validate();
  if (!(timestep >= 0.001 && timestep <= 0.05)) throw Error("timestep: must be in [0.001, 0.05] s");
  if (!(start_clearance >= robot.radius)) throw Error("start_clearance: must be >= robot.radius");
  if (scan.beams < 8 || scan.beams > 4096) throw Error("scan.beams: must be in [8, 4096]");
  if (!(scan.range_max > robot.radius)) throw Error("scan.range_max: must be > robot.radius");
  if (scan.heights.empty()) throw Error("scan.heights: at least one");
  for (double h : scan.heights)
    if (!(h >= 0 && h <= robot.body_height)) throw Error("scan.heights: each within the body's height");
}

}  // namespace relnwm::robot::sim

// One CEM plan from images, moving nothing (POST /api/v1/plan; spec §7): the T context images
// (oldest first) and the goal are preprocessed, encoded in one batch, pooled to the world model's
// states, and the planner rolls candidates out from them. The plan is in the robot frame of the
// newest context image. Not thread-safe (one workspace); callers serialise.
#pragma once
#include <memory>
#include <span>

#include "engine/cem_planner.hpp"
#include "engine/vit_encoder.hpp"
#include "engine/world_model.hpp"
#include "robot/image_io.hpp"

namespace relnwm::server {

class ImagePlanner {
 public:
  /// `encoder` and `model` must outlive the planner; throws relnwm::Error when they do not fit.
  ImagePlanner(const engine::VitEncoder& encoder, const engine::WorldModel& model, int threads, int image_size = 0);
  ~ImagePlanner();

  struct Result {
    engine::Plan plan;
    double encode_ms = 0;  // preprocessing and encoding of T + 1 images
  };
  /// `context` must hold the model's T images. The config's metric_waypoint_spacing and
  /// step_seconds are replaced by the model's (engine::fit_to_model). Throws relnwm::Error for a
  /// wrong count or an invalid config.
  Result plan(std::span<const robot::RgbImage> context, const robot::RgbImage& goal, engine::PlannerConfig config);

 private:
  const engine::VitEncoder& encoder_;
  const engine::WorldModel& model_;
  int threads_, size_;
  std::unique_ptr<engine::VitWorkspace> ws_;
};

}  // namespace relnwm::server

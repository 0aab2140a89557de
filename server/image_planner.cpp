#include "server/image_planner.hpp"

#include <chrono>
#include <cmath>

#include "engine/preprocess.hpp"
#include "engine/world_model_rollout.hpp"

namespace relnwm::server {

ImagePlanner::ImagePlanner(const engine::VitEncoder& encoder, const engine::WorldModel& model, int threads,
                           int image_size)
    : encoder_(encoder), model_(model), threads_(threads), size_(engine::image_size_for(model.config(), encoder.config(), image_size)) {
  ws_ = std::make_unique<engine::VitWorkspace>(
      encoder, engine::VitWorkspaceOptions{.max_batch = model.config().history + 1, .max_height = size_,
                                           .max_width = size_, .threads = threads});
}

ImagePlanner::~ImagePlanner() = default;

ImagePlanner::Result ImagePlanner::plan(std::span<const robot::RgbImage> context, const robot::RgbImage& goal,
                                        engine::PlannerConfig pc) {
  const auto& mc = model_.config();
  const auto& ec = encoder_.config();
  const int t = mc.history, m = mc.state_tokens(), ds = mc.state_dim, grid = size_ / ec.patch_size;
  if (static_cast<int>(context.size()) != t)
    throw Error(std::to_string(context.size()) + " context image" + (context.size() == 1 ? "" : "s") +
                " given, but the model needs history T = " + std::to_string(t));
  pc = engine::fit_to_model(std::move(pc), mc);
  pc.validate();

  const auto t0 = std::chrono::steady_clock::now();
  const std::size_t frame = static_cast<std::size_t>(3) * size_ * size_;
  std::vector<float> pixels((t + 1) * frame);
  for (int i = 0; i <= t; ++i) {
    const robot::RgbImage& img = i < t ? context[i] : goal;
    engine::preprocess_rgb(img.data, img.height, img.width, std::span(pixels).subspan(i * frame, frame), size_, size_);
  }
  encoder_.forward(pixels, t + 1, size_, size_, *ws_);
  const std::size_t state = static_cast<std::size_t>(m) * ds;
  std::vector<float> history(t * state), goal_state(state);
  for (int i = 0; i <= t; ++i)
    engine::pool_patch_grid(ws_->patches(i), grid, grid, ec.embed_dim, mc.state_pool,
                            i < t ? std::span(history).subspan(i * state, state) : std::span(goal_state));
  for (float v : history)
    if (!std::isfinite(v)) throw Error("a context image encodes to non-finite features");
  for (float v : goal_state)
    if (!std::isfinite(v)) throw Error("the goal image encodes to non-finite features");
  Result r;
  r.encode_ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();

  engine::WorldModelRollout rollout(model_, {.max_candidates = pc.samples, .horizon = pc.horizon, .threads = threads_});
  rollout.observe(history);
  engine::CemPlanner planner(pc);
  const bool every_step = pc.energy == engine::EnergyMode::all;
  r.plan = planner.plan([&](std::span<const float> actions, int samples, std::span<float> energies) {
    rollout.rollout(actions, samples, pc.horizon, goal_state, energies, every_step);
  });
  return r;
}

}  // namespace relnwm::server

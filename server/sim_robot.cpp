#include "server/sim_robot.hpp"

#include <cmath>

#include "engine/core/fault_barrier.hpp"
#include "engine/rng.hpp"

namespace relnwm::server {

namespace sim = robot::sim;
using Clock = std::chrono::steady_clock;

SimRobot::SimRobot(const sim::SimConfig& config, std::uint64_t seed, SimRobotOptions options, Clock::time_point epoch)
    : sim_(std::make_unique<sim::Simulator>(config, seed)), options_(options), epoch_(epoch) {
  if (!(options_.camera_hz > 0 && options_.physics_hz >= options_.camera_hz))
    throw Error("sim robot: need camera_hz > 0 and physics_hz >= camera_hz");
  const auto p = sim_->pose();
  pose_ = {{p.x, p.y, p.yaw}, 0.0};
}

SimRobot::~SimRobot() { stop(); }

void SimRobot::start() {
  if (running_.exchange(true)) return;
  thread_ = std::thread([this] { loop(); });
}

void SimRobot::stop() {
  if (!running_.exchange(false)) return;
  if (thread_.joinable()) thread_.join();
  std::lock_guard lock(mu_);  // nobody waits forever on a task that will never run
  for (auto& [task, done] : tasks_) done.set_exception(std::make_exception_ptr(Error("the simulated robot has stopped")));
  tasks_.clear();
}

std::shared_ptr<const StampedFrame> SimRobot::latest_frame() const {
  std::lock_guard lock(mu_);
  return frame_;
}

std::shared_ptr<const robot::Scan> SimRobot::latest_scan() const {
  std::lock_guard lock(mu_);
  return scan_;
}

std::optional<std::pair<engine::Pose2, double>> SimRobot::latest_pose() const {
  std::lock_guard lock(mu_);
  return pose_;
}

void SimRobot::follow(std::vector<Waypoint> waypoints) {
  std::lock_guard lock(mu_);
  waypoints_ = std::move(waypoints);
  drive_.reset();
  new_path_ = true;
}

void SimRobot::drive(const robot::Velocity& v, double hold_s) {
  const double until = seconds_since(epoch_) + hold_s;
  std::lock_guard lock(mu_);
  waypoints_.clear();
  drive_ = {v, until};
  new_path_ = true;
}

nlohmann::json SimRobot::describe() const {
  return {{"kind", "sim"}, {"collisions", collisions_.load()}};
}

void SimRobot::halt() {
  std::lock_guard lock(mu_);
  waypoints_.clear();
  drive_.reset();
  new_path_ = true;
}

std::pair<engine::Pose2, robot::RgbImage> sample_goal_view(sim::Simulator& s, const sim::Pose2& from, double min_m,
                                                           double max_m, std::uint64_t seed, std::optional<double> ahead_m) {
  const auto& grid = s.world().grid;
  const double radius = s.config().robot.radius;
  if (ahead_m) {  // straight ahead, facing the same way
    const engine::Pose2 g = engine::compose({from.x, from.y, from.yaw}, {*ahead_m, 0.0, 0.0});
    const double d = grid.geodesic_distance(from.x, from.y, g.x, g.y, radius);
    if (!grid.is_free(g.x, g.y, radius) || !(d <= *ahead_m * 1.2 + 0.1))
      throw Error("the place " + std::to_string(*ahead_m) + " m straight ahead is not free (or not reachable straight)");
    return {g, sim::to_rgb_image(s.render_at({g.x, g.y, g.theta}))};
  }
  engine::Rng rng(seed, engine::Rng::stream_of("sample_goal"));
  for (int attempt = 0; attempt < 1000; ++attempt) {
    const sim::Pose2 g = grid.sample_free_pose(rng, std::max(0.5, radius));
    const double d = grid.geodesic_distance(from.x, from.y, g.x, g.y, radius);
    if (d >= min_m && d <= max_m) return {{g.x, g.y, g.yaw}, sim::to_rgb_image(s.render_at(g))};
  }
  throw Error("no free place " + std::to_string(min_m) + "-" + std::to_string(max_m) + " m of free path from the robot");
}

std::pair<engine::Pose2, robot::RgbImage> SimRobot::sample_goal_view(double min_m, double max_m, std::uint64_t seed,
                                                                   std::optional<double> ahead_m) {
  std::pair<engine::Pose2, robot::RgbImage> out;
  auto task = [&](sim::Simulator& s) { out = server::sample_goal_view(s, s.pose(), min_m, max_m, seed, ahead_m); };
  std::future<void> done;
  {
    std::lock_guard lock(mu_);
    if (!running_.load()) throw Error("the simulated robot is not running");
    tasks_.emplace_back(task, std::promise<void>());
    done = tasks_.back().second.get_future();
  }
  done.get();
  return out;
}

SimViewRenderer::SimViewRenderer(const sim::SimConfig& config, std::uint64_t seed)
    : sim_(std::make_unique<sim::Simulator>(config, seed)), start_(sim_->pose()) {}

SimViewRenderer::~SimViewRenderer() = default;

std::pair<engine::Pose2, robot::RgbImage> SimViewRenderer::sample_goal_view(const engine::Pose2& odom, double min_m,
                                                                           double max_m, std::uint64_t seed,
                                                                           std::optional<double> ahead_m) {
  const engine::Pose2 start{start_.x, start_.y, start_.yaw};
  const engine::Pose2 w = engine::compose(start, odom);
  std::lock_guard lock(mu_);
  auto [place, image] = server::sample_goal_view(*sim_, {w.x, w.y, w.theta}, min_m, max_m, seed, ahead_m);
  return {engine::between(start, place), std::move(image)};
}

void SimRobot::loop() {
  const double dt = 1.0 / options_.physics_hz, frame_period = 1.0 / options_.camera_hz;
  robot::WaypointFollower follower(options_.follower);
  const robot::SafetyFilter safety(options_.safety);
  double next_frame = seconds_since(epoch_);
  auto next_step = Clock::now();
  while (running_.load()) {
    // the barrier: a step that throws (the renderer, the physics) halts the base; the loop goes on
    guarded("sim", [&] {
      const double now = seconds_since(epoch_);
      const sim::Pose2 p = sim_->pose();
      std::deque<std::pair<std::function<void(sim::Simulator&)>, std::promise<void>>> tasks;
      {
        std::lock_guard lock(mu_);
        if (new_path_) {
          if (drive_) follower.set_velocity(drive_->first, drive_->second);
          else if (!waypoints_.empty()) follower.set_path(waypoints_);
          else if (follower.driving()) follower.set_velocity({}, now);  // driven by hand: a stop command, at once
          else follower.clear();  // a path ramps down to standstill within the limits
          drive_.reset();
          new_path_ = false;
        }
        pose_ = {{p.x, p.y, p.yaw}, now};
        tasks.swap(tasks_);
      }
      for (auto& [task, done] : tasks) {
        try {
          task(*sim_);
          done.set_value();
        } catch (...) {
          done.set_exception(std::current_exception());
        }
      }
      if (now >= next_frame) {  // render on this thread: it owns the OpenGL context
        auto f = std::make_shared<StampedFrame>();
        const sim::Frame frame = sim_->render();
        f->image = sim::to_rgb_image(frame);
        f->rgb8 = frame.rgb;
        f->stamp = now;
        next_frame += frame_period;
        if (next_frame < now) next_frame = now + frame_period;  // fell behind: skip, do not burst
        auto scan = std::make_shared<robot::Scan>(sim_->scan());  // the navigator's memory: what is open around
        scan->stamp = now;
        std::lock_guard lock(mu_);
        frame_ = std::move(f);
        scan_ = std::move(scan);
      }
      // the scan of this instant, while the base translates (0.6 ms of rays)
      const robot::Velocity v = safety.filter_now(follower.step({p.x, p.y, p.yaw}, now, dt), [&] { return sim_->scan(); });
      sim_->step(dt, {v.vx, v.vy, v.omega});
      collisions_.store(sim_->collisions());
    }, [&](const std::string&) { follower.clear(); });
    next_step += std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(dt));
    if (next_step < Clock::now()) next_step = Clock::now();  // real time, never catching up in a burst
    std::this_thread::sleep_until(next_step);
  }
}

}  // namespace relnwm::server

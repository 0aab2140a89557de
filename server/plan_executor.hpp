// Where the navigator's plans are computed (docs/design/navigator.md, "Perception never waits for
// a plan"). The navigator hands a job over and asks at every tick whether its result may be used
// yet, so it goes on encoding frames while a plan is computed:
//   - ThreadPlanExecutor (the server): a worker thread computes it; ready when it is done;
//   - ModelledLatencyExecutor (`relnwm eval navigate`): computes it at once and releases it when
//     the navigator's (simulated) clock has run on by the modelled latency: the measured compute
//     time times a factor, a fixed latency, or nothing (the frozen clock).
// A ComputeLane lets one multi-threaded rollout run at a time in a process (the navigator's plans
// and POST /api/v1/plan take turns): two OpenMP teams on the same cores wait for each other's
// descheduled threads at every barrier.
#pragma once

#include <array>
#include <condition_variable>
#include <functional>
#include <mutex>
#include <string_view>
#include <thread>
#include <utility>

namespace relnwm::server {

class PlanExecutor {
 public:
  virtual ~PlanExecutor() = default;
  /// Starts `job` at `now` (the navigator's clock); one job at a time. The job must not throw.
  virtual void start(std::function<void()> job, double now) = 0;
  /// Whether the job started last has finished and its result may be used at `now`.
  virtual bool ready(double now) = 0;
  /// Blocks until the job started last has finished (its result may be discarded then).
  virtual void wait() = 0;
};

/// One multi-threaded computation at a time (see the file comment). A priority entrant (the
/// navigator's plans: the robot walks on them) goes before those waiting without (POST /api/v1/plan).
class ComputeLane {
 public:
  class Turn {  // held while computing
   public:
    explicit Turn(ComputeLane* lane) : lane_(lane) {}
    Turn(Turn&& o) noexcept : lane_(std::exchange(o.lane_, nullptr)) {}
    Turn& operator=(Turn&&) = delete;
    ~Turn() {
      if (lane_) lane_->leave();
    }

   private:
    ComputeLane* lane_;
  };
  /// Waits for the lane (a priority entrant only for the computation in progress).
  [[nodiscard]] Turn enter(bool priority = false);
  /// Entrants waiting now.
  int waiting() const;

 private:
  void leave();
  mutable std::mutex mu_;
  std::condition_variable cv_;
  bool busy_ = false;
  int priority_waiting_ = 0, waiting_ = 0;
};

class ThreadPlanExecutor final : public PlanExecutor {
 public:
  /// `lane` (may be null) is held while a job runs and must outlive the executor.
  explicit ThreadPlanExecutor(ComputeLane* lane = nullptr);
  ~ThreadPlanExecutor() override;
  ThreadPlanExecutor(const ThreadPlanExecutor&) = delete;
  ThreadPlanExecutor& operator=(const ThreadPlanExecutor&) = delete;
  void start(std::function<void()> job, double now) override;
  bool ready(double now) override;
  void wait() override;

 private:
  void loop();
  ComputeLane* lane_;
  std::mutex mu_;
  std::condition_variable cv_;
  std::function<void()> job_;
  bool busy_ = false, quit_ = false;
  std::thread thread_;
};

/// How `relnwm eval navigate` lets simulated time run while the planner thinks.
enum class PlanClock { measured, fixed, frozen };
constexpr std::array<std::pair<PlanClock, std::string_view>, 3> enum_table(PlanClock) {
  return {{{PlanClock::measured, "measured"}, {PlanClock::fixed, "fixed"}, {PlanClock::frozen, "frozen"}}};
}

class ModelledLatencyExecutor final : public PlanExecutor {
 public:
  /// measured: a plan is ready `factor` × its measured compute time after it started; fixed:
  /// `fixed_s` after; frozen: at once (the clock stands still while the planner thinks).
  ModelledLatencyExecutor(PlanClock clock, double factor, double fixed_s);
  void start(std::function<void()> job, double now) override;
  bool ready(double now) override;
  void wait() override {}
  /// The compute time of the last job (wall-clock seconds).
  double last_compute_s() const { return compute_s_; }

 private:
  PlanClock clock_;
  double factor_, fixed_s_;
  bool pending_ = false;
  double ready_at_ = 0, compute_s_ = 0;
};

}  // namespace relnwm::server

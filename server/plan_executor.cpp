#include "server/plan_executor.hpp"

#include <chrono>

#include "engine/core/error.hpp"

namespace relnwm::server {

ComputeLane::Turn ComputeLane::enter(bool priority) {
  std::unique_lock lock(mu_);
  if (priority) ++priority_waiting_;
  ++waiting_;
  cv_.wait(lock, [&] { return !busy_ && (priority || priority_waiting_ == 0); });
  --waiting_;
  if (priority) --priority_waiting_;
  busy_ = true;
  return Turn(this);
}

int ComputeLane::waiting() const {
  std::lock_guard lock(mu_);
  return waiting_;
}

void ComputeLane::leave() {
  {
    std::lock_guard lock(mu_);
    busy_ = false;
  }
  cv_.notify_all();
}

ThreadPlanExecutor::ThreadPlanExecutor(ComputeLane* lane) : lane_(lane), thread_([this] { loop(); }) {}

ThreadPlanExecutor::~ThreadPlanExecutor() {
  {
    std::lock_guard lock(mu_);
    quit_ = true;
  }
  cv_.notify_all();
  thread_.join();
}

void ThreadPlanExecutor::start(std::function<void()> job, double) {
  std::lock_guard lock(mu_);
  if (busy_) throw Error("plan executor: a plan is already being computed");
  job_ = std::move(job);
  busy_ = true;
  cv_.notify_all();
}

bool ThreadPlanExecutor::ready(double) {
  std::lock_guard lock(mu_);
  return !busy_;
}

void ThreadPlanExecutor::wait() {
  std::unique_lock lock(mu_);
  cv_.wait(lock, [this] { return !busy_; });
}

void ThreadPlanExecutor::loop() {
  std::unique_lock lock(mu_);
  for (;;) {
    cv_.wait(lock, [this] { return quit_ || (busy_ && job_); });
    if (quit_ && !busy_) return;
    if (!job_) continue;
    auto job = std::move(job_);
    job_ = nullptr;
    lock.unlock();
    if (lane_) {
      const auto turn = lane_->enter(/*priority=*/true);
      job();
    } else {
      job();
    }
    lock.lock();
    busy_ = false;
    cv_.notify_all();
    if (quit_) return;
  }
}

ModelledLatencyExecutor::ModelledLatencyExecutor(PlanClock clock, double factor, double fixed_s)
    : clock_(clock), factor_(factor), fixed_s_(fixed_s) {
  if (!(factor_ >= 0) || !(fixed_s_ >= 0)) throw Error("plan clock: factor and fixed latency must be >= 0");
}

void ModelledLatencyExecutor::start(std::function<void()> job, double now) {
  if (pending_) throw Error("plan executor: a plan is already being computed");
  const auto t0 = std::chrono::steady_clock::now();
  job();
  compute_s_ = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  const double latency = clock_ == PlanClock::measured ? factor_ * compute_s_ : clock_ == PlanClock::fixed ? fixed_s_ : 0.0;
  ready_at_ = now + latency;
  pending_ = true;
}

bool ModelledLatencyExecutor::ready(double now) {
  if (!pending_ || now + 1e-9 < ready_at_) return false;
  pending_ = false;
  return true;
}

}  // namespace relnwm::server

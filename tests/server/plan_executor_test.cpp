// Where plans are computed (server/plan_executor.cpp): a worker thread that the caller never waits
// for, and the evaluation's modelled latency on the navigator's clock.
#include "server/plan_executor.hpp"

#include <gtest/gtest.h>

#include <atomic>
#include <chrono>
#include <mutex>
#include <thread>
#include <vector>

#include "engine/core/error.hpp"

namespace relnwm::server {
namespace {

TEST(ThreadPlanExecutor, RunsTheJobOnItsThreadWhileTheCallerGoesOn) {
  ThreadPlanExecutor ex;
  std::atomic<bool> release{false}, ran{false};
  std::thread::id caller = std::this_thread::get_id(), worker;
  ex.start([&] {
    worker = std::this_thread::get_id();
    while (!release.load()) std::this_thread::yield();
    ran = true;
  }, 0.0);
  EXPECT_FALSE(ex.ready(0.0));  // the job waits for us: start() did not
  EXPECT_THROW(ex.start([] {}, 0.0), Error);  // one at a time
  release = true;
  ex.wait();
  EXPECT_TRUE(ran.load());
  EXPECT_TRUE(ex.ready(0.0));
  EXPECT_NE(worker, caller);
}

TEST(ThreadPlanExecutor, TakesTurnsOnTheComputeLane) {
  ComputeLane lane;
  ThreadPlanExecutor ex(&lane);
  std::atomic<bool> ran{false};
  {
    const auto turn = lane.enter();  // someone else's computation
    ex.start([&] { ran = true; }, 0.0);
    while (lane.waiting() < 1) std::this_thread::yield();
    EXPECT_FALSE(ran.load());  // it waits for the lane
  }
  ex.wait();
  EXPECT_TRUE(ran.load());
}

TEST(ComputeLane, ThePriorityEntrantGoesFirst) {
  ComputeLane lane;
  std::vector<int> order;
  std::mutex mu;
  std::thread api, nav;
  {
    const auto busy = lane.enter();  // a computation in progress
    api = std::thread([&] {
      const auto t = lane.enter();
      std::lock_guard g(mu);
      order.push_back(1);
    });
    while (lane.waiting() < 1) std::this_thread::yield();  // the API plan waits first
    nav = std::thread([&] {
      const auto t = lane.enter(/*priority=*/true);
      std::lock_guard g(mu);
      order.push_back(2);
    });
    while (lane.waiting() < 2) std::this_thread::yield();
  }
  api.join();
  nav.join();
  EXPECT_EQ(order, (std::vector<int>{2, 1}));
}

TEST(ModelledLatencyExecutor, ReleasesThePlanWhenTheClockHasRunOn) {
  ModelledLatencyExecutor fixed(PlanClock::fixed, 0.0, 0.8);
  int runs = 0;
  fixed.start([&] { ++runs; }, 10.0);
  EXPECT_EQ(runs, 1);  // computed at once
  EXPECT_FALSE(fixed.ready(10.5));
  EXPECT_TRUE(fixed.ready(10.8));
  EXPECT_FALSE(fixed.ready(10.9));  // released once

  ModelledLatencyExecutor measured(PlanClock::measured, 3.0, 0.0);
  measured.start([] { std::this_thread::sleep_for(std::chrono::milliseconds(40)); }, 0.0);
  EXPECT_GE(measured.last_compute_s(), 0.04);
  EXPECT_FALSE(measured.ready(0.11));  // 3 x >= 40 ms
  EXPECT_TRUE(measured.ready(3.0 * measured.last_compute_s()));

  ModelledLatencyExecutor frozen(PlanClock::frozen, 1.0, 1.0);
  frozen.start([] {}, 5.0);
  EXPECT_TRUE(frozen.ready(5.0));
  EXPECT_THROW(ModelledLatencyExecutor(PlanClock::measured, -1.0, 0.0), Error);
}

}  // namespace
}  // namespace relnwm::server

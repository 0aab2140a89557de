// Thread counts that follow the CPUs the process may use (server/cpus.cpp).
#include "server/cpus.hpp"

#include <gtest/gtest.h>
#include <sched.h>

#include <thread>

namespace relnwm::server {
namespace {

TEST(Cpus, FollowTheThreadsAffinity) {
  const int all = available_cpus();
  ASSERT_GE(all, 1);
  EXPECT_EQ(resolve_threads(0), all);
  EXPECT_EQ(resolve_threads(3), 3);
  int pinned = -1;
  std::thread t([&] {  // affinity is per thread: pin this one to its first CPU, as taskset -c 0 would
    cpu_set_t set;
    CPU_ZERO(&set);
    ASSERT_EQ(sched_getaffinity(0, sizeof set, &set), 0);
    int first = 0;
    while (!CPU_ISSET(first, &set)) ++first;
    CPU_ZERO(&set);
    CPU_SET(first, &set);
    ASSERT_EQ(sched_setaffinity(0, sizeof set, &set), 0);
    pinned = available_cpus();
  });
  t.join();
  EXPECT_EQ(pinned, 1);
}

TEST(Cpus, ReadTheCgroupQuota) {
  EXPECT_EQ(cpus_of_cgroup_v2("200000 100000"), 2);
  EXPECT_EQ(cpus_of_cgroup_v2("150000 100000"), 2);  // 1.5 CPUs: two threads, one of them part-time
  EXPECT_EQ(cpus_of_cgroup_v2("50000 100000"), 1);
  EXPECT_EQ(cpus_of_cgroup_v2("max 100000"), std::nullopt);
  EXPECT_EQ(cpus_of_cgroup_v2(""), std::nullopt);
  EXPECT_EQ(cpus_of_cgroup_v2("garbage"), std::nullopt);
  EXPECT_EQ(cpus_of_cgroup_v1(-1, 100000), std::nullopt);
  EXPECT_EQ(cpus_of_cgroup_v1(400000, 100000), 4);
}

}  // namespace
}  // namespace relnwm::server

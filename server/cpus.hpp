// How many CPUs this process may use: its CPU affinity (taskset, a cgroup cpuset, Docker's
// --cpuset-cpus) and its cgroup's CPU quota (Docker's --cpus, a Kubernetes limit), not the
// machine's core count. Thread counts that say 0 ("every CPU") resolve through it, so a pinned or
// limited process does not start more threads than it can run (OpenMP teams wait for their
// slowest thread).
#pragma once

#include <optional>
#include <string>

namespace relnwm::server {

/// CPUs the calling thread may run on, capped by the cgroup CPU quota; at least 1.
int available_cpus();

/// `threads` if > 0, else available_cpus().
int resolve_threads(int threads);

/// The CPUs a cgroup quota grants, rounded up: cgroup v2 `cpu.max` ("200000 100000" → 2,
/// "max 100000" → none), or cgroup v1 quota and period in microseconds (quota −1 → none).
std::optional<int> cpus_of_cgroup_v2(const std::string& cpu_max);
std::optional<int> cpus_of_cgroup_v1(long long quota_us, long long period_us);

}  // namespace relnwm::server

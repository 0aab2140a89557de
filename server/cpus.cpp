#include "server/cpus.hpp"

#include <sched.h>

#include <algorithm>
#include <cmath>
#include <fstream>
#include <sstream>
#include <thread>

namespace relnwm::server {

namespace {

std::string read_line(const std::string& path) {
  std::ifstream f(path);
  std::string line;
  std::getline(f, line);
  return line;
}

// The quota of this process's cgroup and of every cgroup above it (the tightest applies).
std::optional<int> cgroup_quota() {
  std::optional<int> best;
  auto take = [&](std::optional<int> v) {
    if (v && (!best || *v < *best)) best = v;
  };
  std::ifstream self("/proc/self/cgroup");
  std::string line;
  while (std::getline(self, line)) {
    const auto a = line.find(':'), b = line.find(':', a + 1);
    if (a == std::string::npos || b == std::string::npos) continue;
    const std::string controllers = line.substr(a + 1, b - a - 1);
    std::string path = line.substr(b + 1);
    const bool v2 = line.compare(0, 2, "0:") == 0 && controllers.empty();
    const bool v1 = controllers.find("cpu") != std::string::npos && controllers.find("cpuset") != 0;
    if (!v2 && !v1) continue;
    for (;;) {
      if (v2) {
        const std::string m = read_line("/sys/fs/cgroup" + path + "/cpu.max");
        if (!m.empty()) take(cpus_of_cgroup_v2(m));
      } else {
        for (const std::string root : {"/sys/fs/cgroup/cpu,cpuacct", "/sys/fs/cgroup/cpu"}) {
          const std::string q = read_line(root + path + "/cpu.cfs_quota_us"), p = read_line(root + path + "/cpu.cfs_period_us");
          if (!q.empty() && !p.empty()) {
            try {
              take(cpus_of_cgroup_v1(std::stoll(q), std::stoll(p)));
            } catch (const std::exception&) {
            }
            break;
          }
        }
      }
      if (path.empty() || path == "/") break;
      const auto up = path.find_last_of('/');
      path = up == 0 || up == std::string::npos ? "/" : path.substr(0, up);
    }
  }
  return best;
}

}  // namespace

std::optional<int> cpus_of_cgroup_v2(const std::string& cpu_max) {
  std::istringstream in(cpu_max);
  std::string quota;
  long long period = 0;
  if (!(in >> quota >> period) || quota == "max" || period <= 0) return std::nullopt;
  try {
    return cpus_of_cgroup_v1(std::stoll(quota), period);
  } catch (const std::exception&) {
    return std::nullopt;
  }
}

std::optional<int> cpus_of_cgroup_v1(long long quota_us, long long period_us) {
  if (quota_us <= 0 || period_us <= 0) return std::nullopt;
  return std::max(1, static_cast<int>(std::ceil(static_cast<double>(quota_us) / static_cast<double>(period_us) - 1e-9)));
}

int available_cpus() {
  int n = 0;
  cpu_set_t set;
  CPU_ZERO(&set);
  if (sched_getaffinity(0, sizeof set, &set) == 0) n = CPU_COUNT(&set);
  if (n <= 0) n = static_cast<int>(std::thread::hardware_concurrency());
  static const std::optional<int> quota = cgroup_quota();  // fixed for the process's life in practice
  if (quota) n = std::min(n, *quota);
  return std::max(n, 1);
}

int resolve_threads(int threads) { return threads > 0 ? threads : available_cpus(); }

}  // namespace relnwm::server

#include "engine/core/error.hpp"

#include <cstdio>
#include <cstdlib>

namespace relnwm {

void demand_failed(const char* condition, const char* file, int line, const char* func) {
  std::fprintf(stderr, "relnwm: internal error: %s:%d: %s(): RELNWM_DEMAND(%s) failed\n", file, line,
               func, condition);
  std::fflush(stderr);
  std::abort();
}

}  // namespace relnwm

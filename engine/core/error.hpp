// relnwm::Error, the one exception type for failures at boundaries (files, config, network, user
// input), and RELNWM_DEMAND, an always-on check for programming errors that aborts with a location.
#pragma once

#include <stdexcept>
#include <string>

namespace relnwm {

/// An error at a boundary: what failed and where ("weights.safetensors: tensor 'norm.weight': ...").
/// Context is prepended as the error travels outwards, so the message reads from outermost to cause.
class Error : public std::runtime_error {
 public:
  explicit Error(const std::string& what) : std::runtime_error(what) {}

  /// Returns a copy of this error whose message is prefixed with `context: `.
  [[nodiscard]] Error with_context(const std::string& context) const {
    return Error(context + ": " + what());
  }
};

[[noreturn]] void demand_failed(const char* condition, const char* file, int line, const char* func);

}  // namespace relnwm

/// Always-on invariant check; aborts with file, line and condition. For bugs, not for bad input.
#define RELNWM_DEMAND(cond)                                                            \
  do {                                                                                 \
    if (!(cond)) ::relnwm::demand_failed(#cond, __FILE__, __LINE__, __func__);        \
  } while (0)

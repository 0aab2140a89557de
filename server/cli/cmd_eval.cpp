// relnwm eval: the evaluation runners, one action each. An action lives in its own file
// (cmd_eval_<action>.cpp), is declared in commands.hpp and gets one row in kActions below.
#include <cstdio>

#include "server/cli/args.hpp"
#include "server/cli/commands.hpp"

namespace relnwm::cli {

namespace {

struct Action {
  const char* name;
  const char* summary;
  int (*run)(std::span<const std::string>);
};

constexpr Action kActions[] = {
    {"trajectory", "offline NWM trajectory prediction: plan on dataset samples, ATE / RPE against the poses",
     eval_trajectory},
    {"navigate", "closed-loop image-goal navigation in unseen simulated worlds: success rate, SPL", eval_navigate},
    {"arrival", "calibrates arrival_energy: the goal energy against the true distance in simulated worlds", eval_arrival},
};

std::string synopsis() {
  std::string s = "eval ";
  for (const auto& a : kActions) s += std::string(&a == kActions ? "" : "|") + a.name;
  return s + " ... (relnwm eval ACTION --help)";
}

}  // namespace

int cmd_eval(std::span<const std::string> args) {
  if (args.empty()) throw UsageError("expected an action: " + synopsis());
  if (args[0] == "--help" || args[0] == "-h") {
    std::printf("usage: relnwm %s\n\nactions:\n", synopsis().c_str());
    for (const auto& a : kActions) std::printf("  %-12s %s\n", a.name, a.summary);
    return 0;
  }
  for (const auto& a : kActions)
    if (args[0] == a.name) return a.run(args.subspan(1));
  throw UsageError("unknown action '" + args[0] + "': " + synopsis());
}

}  // namespace relnwm::cli

// relnwm: one binary, one subcommand per job. Exit codes: 0 success, 1 failure (one line on
// stderr), 2 usage error.
#include <cstdio>
#include <exception>
#include <string>
#include <vector>

#include "engine/core/error.hpp"
#include "server/cli/args.hpp"
#include "server/cli/commands.hpp"

namespace {

struct Command {
  const char* name;
  const char* summary;
  int (*run)(std::span<const std::string>);
};

constexpr Command kCommands[] = {
    {"encode", "encode images into DINOv3 features", relnwm::cli::cmd_encode},
    {"encoder", "manage encoder weights (init)", relnwm::cli::cmd_encoder},
    {"bench", "benchmarks that print figures (encoder)", relnwm::cli::cmd_bench},
};

void print_usage(std::FILE* out) {
  std::fprintf(out, "usage: relnwm COMMAND [ARGS...]\n\nImage-goal navigation with a latent world model.\n\ncommands:\n");
  for (const auto& c : kCommands) std::fprintf(out, "  %-10s %s\n", c.name, c.summary);
  std::fprintf(out, "\nrelnwm COMMAND --help shows a command's options.\n");
}

}  // namespace

int main(int argc, char** argv) {
  std::vector<std::string> args(argv + 1, argv + argc);
  if (args.empty()) {
    print_usage(stderr);
    return 2;
  }
  if (args[0] == "--help" || args[0] == "-h" || args[0] == "help") {
    print_usage(stdout);
    return 0;
  }
  if (args[0] == "--version") {
    std::printf("relnwm 0.1.0\n");
    return 0;
  }
  for (const auto& c : kCommands) {
    if (args[0] != c.name) continue;
    try {
      return c.run(std::span(args).subspan(1));
    } catch (const relnwm::cli::UsageError& e) {
      std::fprintf(stderr, "relnwm %s: usage error: %s (see relnwm %s --help)\n", c.name, e.what(), c.name);
      return 2;
    } catch (const relnwm::Error& e) {
      std::fprintf(stderr, "relnwm %s: error: %s\n", c.name, e.what());
      return 1;
    } catch (const std::exception& e) {
      std::fprintf(stderr, "relnwm %s: internal error: %s\n", c.name, e.what());
      return 1;
    }
  }
  std::fprintf(stderr, "relnwm: unknown command '%s' (see relnwm --help)\n", args[0].c_str());
  return 2;
}

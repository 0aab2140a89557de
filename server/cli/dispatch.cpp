#include "server/cli/dispatch.hpp"

#include <cstdio>
#include <cstdlib>
#include <exception>
#include <filesystem>
#include <vector>

#include "engine/core/error.hpp"
#include "server/cli/args.hpp"

namespace relnwm::cli {

namespace {

void print_usage(std::span<const Command> commands, const char* program, std::FILE* out) {
  std::fprintf(out, "usage: %s COMMAND [ARGS...]\n\nImage-goal navigation with a latent world model.\n\ncommands:\n",
               program);
  for (const auto& c : commands) std::fprintf(out, "  %-10s %s\n", c.name, c.summary);
  std::fprintf(out, "\n%s COMMAND --help shows a command's options.\n", program);
}

}  // namespace

std::string self_dir() {
  std::error_code ec;
  const auto p = std::filesystem::read_symlink("/proc/self/exe", ec);
  return ec ? std::string(".") : p.parent_path().string();
}

std::string config_dir() {
  namespace fs = std::filesystem;
  if (const char* env = std::getenv("RELNWM_CONFIG_DIR"); env && *env) return env;
  const fs::path self = self_dir();
  // beside the binary, a build folder inside the source tree, an install (bin/../share/relnwm), and
  // last the source tree the binary was built from (a build folder anywhere else)
  for (const fs::path& c : {self / "config", self.parent_path() / "config", self.parent_path() / "share" / "relnwm" / "config",
                            fs::path(RELNWM_SOURCE_CONFIG_DIR)}) {
    std::error_code ec;
    if (fs::is_directory(c, ec)) return c.string();
  }
  return {};
}

int dispatch(std::span<const Command> commands, int argc, char** argv, const char* program) {
  std::vector<std::string> args(argv + 1, argv + argc);
  if (args.empty()) {
    print_usage(commands, program, stderr);
    return 2;
  }
  if (args[0] == "--help" || args[0] == "-h" || args[0] == "help") {
    print_usage(commands, program, stdout);
    return 0;
  }
  if (args[0] == "--version") {
    std::printf("%s 0.1.0\n", program);
    return 0;
  }
  for (const auto& c : commands) {
    if (args[0] != c.name) continue;
    try {
      return c.run(std::span(args).subspan(1));
    } catch (const UsageError& e) {
      std::fprintf(stderr, "%s %s: usage error: %s (see %s %s --help)\n", program, c.name, e.what(), program, c.name);
      return 2;
    } catch (const Error& e) {
      std::fprintf(stderr, "%s %s: error: %s\n", program, c.name, e.what());
      return 1;
    } catch (const std::exception& e) {
      std::fprintf(stderr, "%s %s: internal error: %s\n", program, c.name, e.what());
      return 1;
    }
  }
  std::fprintf(stderr, "%s: unknown command '%s' (see %s --help)\n", program, args[0].c_str(), program);
  return 2;
}

}  // namespace relnwm::cli

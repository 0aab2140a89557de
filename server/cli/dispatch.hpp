// The dispatch shared by the relnwm and relnwm-train executables: a command table, --help, and the
// exit codes (0 success, 1 failure with one line on stderr, 2 usage error).
#pragma once

#include <span>
#include <string>

namespace relnwm::cli {

struct Command {
  const char* name;
  const char* summary;
  int (*run)(std::span<const std::string>);
};

/// Runs the command argv[1] names, catching every error into its exit code.
int dispatch(std::span<const Command> commands, int argc, char** argv, const char* program);

/// The directory of the running executable (where relnwm-train and relnwm-torch-reference live).
std::string self_dir();

/// The project's config/ directory: $RELNWM_CONFIG_DIR, else config/ beside or above the directory
/// of the running executable (a build directory inside the checkout, or an install prefix's bin/: share/relnwm/config),
/// else the source tree's config/ it was built from (a build directory anywhere else).
/// Empty when none exists.
std::string config_dir();

}  // namespace relnwm::cli

// relnwm: one binary, one subcommand per job. Exit codes: 0 success, 1 failure (one line on
// stderr), 2 usage error. `train` runs relnwm-train, built beside it with libtorch, so that this
// binary (the one that runs on the robot) never loads libtorch.
#include <unistd.h>

#include <cstdio>
#include <filesystem>
#include <vector>

#include "engine/core/error.hpp"
#include "server/cli/commands.hpp"
#include "server/cli/dispatch.hpp"

namespace {

// Replaces this process with `relnwm-train COMMAND ARGS...`.
[[noreturn]] void run_trainer(const char* command, std::span<const std::string> args) {
  const std::string exe = relnwm::cli::self_dir() + "/relnwm-train";
  if (!std::filesystem::exists(exe))
    throw relnwm::Error("this build has no trainer (" + exe +
                        " is absent: install libtorch-dev and reconfigure with -DRELNWM_WITH_TRAINER=ON)");
  std::vector<std::string> owned = {exe, command};
  owned.insert(owned.end(), args.begin(), args.end());
  std::vector<char*> argv;
  for (auto& s : owned) argv.push_back(s.data());
  argv.push_back(nullptr);
  std::fflush(stdout);
  execv(exe.c_str(), argv.data());
  throw relnwm::Error("cannot run " + exe);
}

int cmd_train(std::span<const std::string> args) { run_trainer("train", args); }

// `encoder train ...` is the trainer's; `encoder init` is this binary's
int cmd_encoder(std::span<const std::string> args) {
  if (!args.empty() && args[0] == "train") run_trainer("encoder-train", args.subspan(1));
  return relnwm::cli::cmd_encoder(args);
}

constexpr relnwm::cli::Command kCommands[] = {
    {"serve", "the onboard server: HTTP API, live streams, web UI (embedded sim by default)", relnwm::cli::cmd_serve},
    {"replay", "a recording of serve played back in the web UI (camera, path, plans)", relnwm::cli::cmd_replay},
    {"encode", "encode images into DINOv3 features", relnwm::cli::cmd_encode},
    {"encoder", "encoder weights: init (random), train (on posed frames; runs relnwm-train)", cmd_encoder},
    {"model", "manage world-model weights (init)", relnwm::cli::cmd_model},
    {"plan", "plan actions from context images to a goal image", relnwm::cli::cmd_plan},
    {"dataset", "datasets: encode a GNM-layout dataset into a feature cache", relnwm::cli::cmd_dataset},
    {"train", "train the world model on a feature cache (runs relnwm-train)", cmd_train},
    {"eval", "evaluations: trajectory (offline NWM planning, ATE / RPE), navigate (closed loop)", relnwm::cli::cmd_eval},
    {"sim", "look at the simulator's procedural worlds (snapshot)", relnwm::cli::cmd_sim},
    {"bench", "benchmarks that print figures (encoder, planner, sim)", relnwm::cli::cmd_bench},
};

}  // namespace

int main(int argc, char** argv) { return relnwm::cli::dispatch(kCommands, argc, argv, "relnwm"); }

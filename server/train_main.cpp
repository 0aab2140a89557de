// relnwm-train: the commands that need libtorch (`relnwm train` runs this), kept out of the relnwm
// binary so that the robot's process never loads it.
#include "server/cli/commands.hpp"
#include "server/cli/dispatch.hpp"

namespace {

constexpr relnwm::cli::Command kCommands[] = {
    {"train", "train the world model on a feature cache", relnwm::cli::cmd_train},
    {"encoder-train", "train an encoder on posed frames (relnwm encoder train)", relnwm::cli::cmd_encoder_train},
    {"bench-rollouts", "time the libtorch world model's rollouts (for relnwm bench planner)",
     relnwm::cli::cmd_bench_rollouts},
};

}  // namespace

int main(int argc, char** argv) { return relnwm::cli::dispatch(kCommands, argc, argv, "relnwm-train"); }

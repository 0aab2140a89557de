// The relnwm subcommands. Each returns the process exit code (0 success); usage errors are thrown
// as cli::UsageError (exit 2) and failures as relnwm::Error (exit 1), both caught in main().
#pragma once

#include <optional>
#include <span>
#include <string>

namespace relnwm::engine {
class VitEncoder;
struct WorldModelConfig;
enum class Precision;
}  // namespace relnwm::engine
namespace relnwm::server {
struct Recognizer;
}  // namespace relnwm::server

namespace relnwm::cli {

class ParsedArgs;

int cmd_serve(std::span<const std::string> args);
int cmd_replay(std::span<const std::string> args);
int cmd_encode(std::span<const std::string> args);
int cmd_encoder(std::span<const std::string> args);
int cmd_bench(std::span<const std::string> args);
int bench_viewers(std::span<const std::string> args);  // relnwm bench viewers
int bench_navigator(std::span<const std::string> args);  // relnwm bench navigator
int cmd_model(std::span<const std::string> args);
int cmd_plan(std::span<const std::string> args);
int cmd_dataset(std::span<const std::string> args);
int cmd_sim(std::span<const std::string> args);
int cmd_eval(std::span<const std::string> args);
// The actions of `relnwm eval` (server/cli/cmd_eval.cpp holds their table):
int eval_trajectory(std::span<const std::string> args);
int eval_navigate(std::span<const std::string> args);
int eval_arrival(std::span<const std::string> args);
/// The evaluations' --model (default: the shipped demo model; a UsageError when there is none) and
/// --weights (default: the random ViT-S/16 of seed 0), refused when the model was made for another encoder.
std::string eval_model_path(const ParsedArgs& a);
/// --precision fp32|bf16|fp16 (fp32 when absent); a UsageError names the choices.
engine::Precision precision_arg(const ParsedArgs& a);
engine::VitEncoder eval_encoder(const ParsedArgs& a, const engine::WorldModelConfig& mc, const std::string& model_path,
                                engine::Precision precision);
/// The encoder a model runs with: `weights` when given (its encoder_id must be the model's), else the
/// one the model names among those the project has: the shipped demo encoder
/// (config/demo/encoder.safetensors) or the deterministic random ViT-S/16 of seed 0; its products
/// in `precision`.
engine::VitEncoder encoder_for_model(const std::string& weights, const engine::WorldModelConfig& mc,
                                     const std::string& model_path, const std::string& how_to_set,
                                     engine::Precision precision);
// relnwm-train only (libtorch):
int cmd_train(std::span<const std::string> args);
int cmd_encoder_train(std::span<const std::string> args);  // relnwm-train encoder-train
int cmd_bench_rollouts(std::span<const std::string> args);

/// Threads to use by default: the CPUs this process may use (affinity, cgroup quota).
int default_threads();

/// The navigator's recognizer of a weights file (empty: none): the encoder loaded into `storage`,
/// its input size and pooling from the file's metadata (encoder_defaults_of).
std::optional<server::Recognizer> load_recognizer(const std::string& weights, std::optional<engine::VitEncoder>& storage);

/// The encoder identifier a weights file carries (`relnwm.encoder_id`, as `encoder init` writes it),
/// else "dinov3_vits16" (the official files carry no relnwm metadata). Caches and models record it.
std::string encoder_id_of(const std::string& weights);
/// What an encoder file says it runs at (relnwm.image_size, relnwm.state_pool metadata of a trained
/// encoder); DINOv3 ViT-S/16's 224 and 2 when it says nothing.
struct EncoderDefaults {
  int image_size = 224;
  int state_pool = 2;
};
EncoderDefaults encoder_defaults_of(const std::string& weights);
/// The encoder of a server config (`weights` empty: the deterministic random ViT-S/16 of seed 0, the
/// demo's), refused with an Error naming both when the model `mc` (from `model_path`) was made for another.
engine::VitEncoder server_encoder(const std::string& weights, const engine::WorldModelConfig& mc, const std::string& model_path,
                                  engine::Precision precision);

}  // namespace relnwm::cli

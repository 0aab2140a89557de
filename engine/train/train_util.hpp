// What the world-model trainer and the encoder trainer share: the learning-rate schedule, the
// progress line, the loss-history CSV, and the parts of a checkpoint that are not the model's
// (format tag, the torch generator's state, the atomic write).
//
// Include only from train code and tests: this header pulls in libtorch.
#pragma once

#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wunused-parameter"
#include <torch/torch.h>
#pragma GCC diagnostic pop

#include <chrono>
#include <string>
#include <vector>

namespace relnwm::train {

/// Linear warm-up from 0 to `lr` over `warmup` steps, then a cosine decay to `min_lr` at `total`.
/// `step` is the 0-based index of the step about to be taken.
double cosine_lr(double lr, double min_lr, int warmup, int step, int total);

/// "m:ss" or "h:mm:ss"; "?" for a negative or non-finite time.
std::string fmt_duration(double seconds);

/// "<dir>/<stem>" for "<dir>/<stem>.safetensors" (any other name is kept whole).
std::string stem_path(const std::string& out);

/// Writes `header` and one line per row (NaN as an empty field) to path.tmp, then renames it into place.
void write_csv_atomic(const std::string& path, const std::string& header, const std::vector<std::vector<double>>& rows);

/// A history as a [rows, columns] float64 tensor (for a checkpoint) and back.
torch::Tensor rows_to_tensor(const std::vector<std::vector<double>>& rows, int columns);
std::vector<std::vector<double>> tensor_to_rows(const torch::Tensor& t);

/// The torch CPU generator's state into / out of a checkpoint archive (key "rng_cpu").
void save_torch_rng(torch::serialize::OutputArchive& archive);
void load_torch_rng(torch::serialize::InputArchive& archive);
/// Saves to path.tmp, then renames it into place. Throws relnwm::Error.
void save_archive_atomic(torch::serialize::OutputArchive& archive, const std::string& path);

/// The \r progress line of a trainer on stderr: "[####....] step/total <text> it/s ETA".
class ProgressLine {
 public:
  ProgressLine(int start_step, int stop_step, int total);
  void update(int step, const std::string& text);

 private:
  int start_, stop_, total_;
  std::chrono::steady_clock::time_point t0_;
};

}  // namespace relnwm::train

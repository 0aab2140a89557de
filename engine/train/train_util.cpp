#include "engine/train/train_util.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <mutex>
#include <numbers>

#include "engine/core/error.hpp"

namespace relnwm::train {

namespace fs = std::filesystem;

double cosine_lr(double lr, double min_lr, int warmup, int step, int total) {
  if (warmup > 0 && step < warmup) return lr * static_cast<double>(step + 1) / warmup;
  const int decay = std::max(1, total - warmup);
  const double progress = std::clamp(static_cast<double>(step - warmup) / decay, 0.0, 1.0);
  return min_lr + 0.5 * (lr - min_lr) * (1.0 + std::cos(std::numbers::pi * progress));
}

std::string fmt_duration(double seconds) {
  if (!std::isfinite(seconds) || seconds < 0) return "?";
  const long s = std::lround(seconds);
  char buf[32];
  if (s >= 3600)
    std::snprintf(buf, sizeof buf, "%ld:%02ld:%02ld", s / 3600, (s / 60) % 60, s % 60);
  else
    std::snprintf(buf, sizeof buf, "%ld:%02ld", s / 60, s % 60);
  return buf;
}

std::string stem_path(const std::string& out) {
  fs::path p(out);
  if (p.extension() == ".safetensors") p.replace_extension();
  return p.string();
}

namespace {

void rename_into_place(const std::string& tmp, const std::string& path) {
  std::error_code ec;
  fs::rename(tmp, path, ec);
  if (ec) throw Error(path + ": cannot rename into place: " + ec.message());
}

}  // namespace

void write_csv_atomic(const std::string& path, const std::string& header, const std::vector<std::vector<double>>& rows) {
  const std::string tmp = path + ".tmp";
  {
    std::ofstream out(tmp, std::ios::trunc);
    out << header << '\n';
    for (const auto& r : rows) {
      for (std::size_t i = 0; i < r.size(); ++i) {
        if (i) out << ',';
        if (std::isfinite(r[i])) {
          char buf[64];
          std::snprintf(buf, sizeof buf, "%.9g", r[i]);
          out << buf;
        }
      }
      out << '\n';
    }
    if (!out) throw Error(tmp + ": cannot write");
  }
  rename_into_place(tmp, path);
}

torch::Tensor rows_to_tensor(const std::vector<std::vector<double>>& rows, int columns) {
  auto t = torch::full({static_cast<std::int64_t>(rows.size()), columns}, std::nan(""), torch::kFloat64);
  auto a = t.accessor<double, 2>();
  for (std::size_t i = 0; i < rows.size(); ++i)
    for (int j = 0; j < columns && j < static_cast<int>(rows[i].size()); ++j) a[static_cast<std::int64_t>(i)][j] = rows[i][j];
  return t;
}

std::vector<std::vector<double>> tensor_to_rows(const torch::Tensor& t) {
  const auto c = t.to(torch::kFloat64).contiguous();
  std::vector<std::vector<double>> rows(static_cast<std::size_t>(c.size(0)));
  auto a = c.accessor<double, 2>();
  for (std::size_t i = 0; i < rows.size(); ++i)
    for (std::int64_t j = 0; j < c.size(1); ++j) rows[i].push_back(a[static_cast<std::int64_t>(i)][j]);
  return rows;
}

void save_torch_rng(torch::serialize::OutputArchive& archive) {
  auto gen = at::detail::getDefaultCPUGenerator();
  std::lock_guard<std::mutex> lock(gen.mutex());
  archive.write("rng_cpu", gen.get_state());
}

void load_torch_rng(torch::serialize::InputArchive& archive) {
  torch::Tensor t;
  archive.read("rng_cpu", t);
  auto gen = at::detail::getDefaultCPUGenerator();
  std::lock_guard<std::mutex> lock(gen.mutex());
  gen.set_state(t);
}

void save_archive_atomic(torch::serialize::OutputArchive& archive, const std::string& path) {
  const std::string tmp = path + ".tmp";
  archive.save_to(tmp);
  rename_into_place(tmp, path);
}

ProgressLine::ProgressLine(int start_step, int stop_step, int total)
    : start_(start_step), stop_(stop_step), total_(std::max(1, total)), t0_(std::chrono::steady_clock::now()) {}

void ProgressLine::update(int step, const std::string& text) {
  const double elapsed = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0_).count();
  const double rate = (step - start_) / std::max(elapsed, 1e-9);
  const int width = 24, filled = static_cast<int>(static_cast<double>(width) * step / total_);
  std::string bar(static_cast<std::size_t>(std::clamp(filled, 0, width)), '#');
  bar.resize(static_cast<std::size_t>(width), '.');
  std::fprintf(stderr, "\r[%s] %d/%d %s %.2f it/s ETA %s   ", bar.c_str(), step, total_, text.c_str(), rate,
               fmt_duration((stop_ - step) / rate).c_str());
  if (step == stop_) std::fputc('\n', stderr);
  std::fflush(stderr);
}

}  // namespace relnwm::train

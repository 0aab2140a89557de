// Tests for the relnwm command line, run as a real process (server/main.cpp, server/cli/*).
#include <gtest/gtest.h>
#include <sys/wait.h>

#include <fstream>
#include <sstream>

#include "engine/safetensors.hpp"
#include "tests/test_util.hpp"

namespace relnwm {
namespace {

struct Result {
  int code;
  std::string out, err;
};

std::string slurp(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  std::ostringstream s;
  s << in.rdbuf();
  return s.str();
}

Result run(const std::string& args) {
  static test::TempDir dir;
  const std::string out = dir.file("stdout"), err = dir.file("stderr");
  const int status = std::system((std::string(RELNWM_BINARY) + " " + args + " >" + out + " 2>" + err).c_str());
  return {WIFEXITED(status) ? WEXITSTATUS(status) : -1, slurp(out), slurp(err)};
}

const std::string kRoom = std::string(RELNWM_TEST_DATA_DIR) + "/room.png";

// A small architecture so that the tests run in well under a second.
std::string small_weights(const test::TempDir& dir, int seed = 1) {
  std::ofstream(dir.file("small.json")) << R"({"embed_dim": 32, "num_heads": 2, "ffn_dim": 64, "depth": 2})";
  const std::string path = dir.file("small-" + std::to_string(seed) + ".safetensors");
  const auto r = run("encoder init --seed " + std::to_string(seed) + " --out " + path + " --config " + dir.file("small.json"));
  EXPECT_EQ(r.code, 0) << r.err;
  return path;
}

TEST(Cli, ExitCodesAndHelp) {
  EXPECT_EQ(run("").code, 2);
  const auto help = run("--help");
  EXPECT_EQ(help.code, 0);
  EXPECT_NE(help.out.find("encode"), std::string::npos);
  const auto unknown = run("frobnicate");
  EXPECT_EQ(unknown.code, 2);
  EXPECT_NE(unknown.err.find("unknown command 'frobnicate'"), std::string::npos);
  for (const char* cmd : {"encode", "encoder", "bench"}) {
    const auto r = run(std::string(cmd) + " --help");
    EXPECT_EQ(r.code, 0) << cmd;
    EXPECT_NE(r.out.find("usage: relnwm " + std::string(cmd)), std::string::npos) << r.out;
  }
}

TEST(Cli, UsageErrorsExitTwoWithOneLine) {
  for (const char* args : {"encode", "encode x.png", "encode x.png --weights w --pool many", "encode --bogus 1 x.png",
                           "encoder init --out", "encoder destroy --out x", "bench gpu"}) {
    const auto r = run(args);
    EXPECT_EQ(r.code, 2) << args << ": " << r.err;
    EXPECT_EQ(std::count(r.err.begin(), r.err.end(), '\n'), 1) << args << ": " << r.err;
  }
}

TEST(Cli, EncoderInitIsDeterministic) {
  test::TempDir dir;
  const auto a = small_weights(dir, 5);
  const std::string b = dir.file("again.safetensors");
  ASSERT_EQ(run("encoder init --seed 5 --out " + b + " --config " + dir.file("small.json")).code, 0);
  EXPECT_EQ(slurp(a), slurp(b));
  EXPECT_NE(slurp(a), slurp(small_weights(dir, 6)));
  // the config file is checked like every config: an unknown key fails with its name
  std::ofstream(dir.file("typo.json")) << R"({"embed_dimm": 32})";
  const auto r = run("encoder init --out " + dir.file("t.safetensors") + " --config " + dir.file("typo.json"));
  EXPECT_EQ(r.code, 1);
  EXPECT_NE(r.err.find("embed_dimm: unknown key"), std::string::npos) << r.err;
}

TEST(Cli, EncodeWritesShapesAndTimings) {
  test::TempDir dir;
  const auto w = small_weights(dir);
  const std::string out = dir.file("feat.safetensors");
  const auto r = run("encode " + kRoom + " " + kRoom + " --weights " + w + " --pool 2 --threads 2 --out " + out);
  ASSERT_EQ(r.code, 0) << r.err;
  EXPECT_NE(r.out.find("image " + kRoom + ": 640x480"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("patches [2,49,32]"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("ms per image"), std::string::npos) << r.out;
  const auto f = engine::SafetensorsFile::open(out);
  EXPECT_EQ(f.find("patches")->shape, (std::vector<std::int64_t>{2, 49, 32}));
  EXPECT_EQ(f.find("registers")->shape, (std::vector<std::int64_t>{2, 4, 32}));
  const auto p = f.read_f32("patches");
  // the same image twice in one batch: the same features (to rounding: kernel tails differ per row)
  const std::span<const float> all(p);
  EXPECT_LT(test::max_abs_diff(all.subspan(0, 49 * 32), all.subspan(49 * 32)), 1e-5);
  EXPECT_GT(std::abs(p[0]) + std::abs(p[1]), 0.0f);
}

TEST(Cli, FailuresExitOneNamingTheCulprit) {
  test::TempDir dir;
  const auto w = small_weights(dir);
  auto r = run("encode " + kRoom + " --weights " + dir.file("none.safetensors"));
  EXPECT_EQ(r.code, 1);
  EXPECT_NE(r.err.find("none.safetensors"), std::string::npos) << r.err;
  // a truncated weights file
  const std::string bytes = slurp(w);
  std::ofstream(dir.file("cut.safetensors"), std::ios::binary) << bytes.substr(0, bytes.size() / 2);
  r = run("encode " + kRoom + " --weights " + dir.file("cut.safetensors"));
  EXPECT_EQ(r.code, 1);
  EXPECT_NE(r.err.find("cut.safetensors"), std::string::npos) << r.err;
  EXPECT_EQ(std::count(r.err.begin(), r.err.end(), '\n'), 1) << r.err;
  // a file that is not an image
  std::ofstream(dir.file("notes.png")) << "not an image";
  r = run("encode " + dir.file("notes.png") + " --weights " + w);
  EXPECT_EQ(r.code, 1);
  EXPECT_NE(r.err.find("notes.png: not a decodable image"), std::string::npos) << r.err;
}

TEST(Cli, BenchPrintsTheSummaryLine) {
  test::TempDir dir;
  const auto w = small_weights(dir);
  const auto r = run("bench encoder --weights " + w + " --runs 2 --size 32 --no-torch");
  ASSERT_EQ(r.code, 0) << r.err;
  EXPECT_NE(r.out.find("bench encoder ms_per_frame="), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("ceiling_gflops="), std::string::npos) << r.out;
}

}  // namespace
}  // namespace relnwm

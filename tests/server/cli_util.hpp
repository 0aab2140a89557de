// Running the real relnwm binary in tests: its exit code, stdout and stderr.
#pragma once

#include <sys/wait.h>

#include <cstdlib>
#include <fstream>
#include <sstream>
#include <string>

#include <gtest/gtest.h>

#include "tests/test_util.hpp"

namespace relnwm {

struct Result {
  int code;
  std::string out, err;
};

inline std::string slurp(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  std::ostringstream s;
  s << in.rdbuf();
  return s.str();
}

inline Result run(const std::string& args) {
  static test::TempDir dir;
  const std::string out = dir.file("stdout"), err = dir.file("stderr");
  const int status = std::system((std::string(RELNWM_BINARY) + " " + args + " >" + out + " 2>" + err).c_str());
  return {WIFEXITED(status) ? WEXITSTATUS(status) : -1, slurp(out), slurp(err)};
}

inline const std::string kRoom = std::string(RELNWM_TEST_DATA_DIR) + "/room.png";

// A small architecture so that the tests run in well under a second.
inline std::string small_weights(const test::TempDir& dir, int seed = 1) {
  std::ofstream(dir.file("small.json")) << R"({"embed_dim": 32, "num_heads": 2, "ffn_dim": 64, "depth": 2})";
  const std::string path = dir.file("small-" + std::to_string(seed) + ".safetensors");
  const auto r = run("encoder init --seed " + std::to_string(seed) + " --out " + path + " --config " + dir.file("small.json"));
  EXPECT_EQ(r.code, 0) << r.err;
  return path;
}

}  // namespace relnwm

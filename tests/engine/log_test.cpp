// Tests for engine/core/log.cpp
#include "engine/core/log.hpp"

#include <gtest/gtest.h>

#include "tests/test_util.hpp"

namespace relnwm::log {
namespace {

TEST(Log, OneParsableLinePerEvent) {
  set_level(Level::info);
  testing::internal::CaptureStderr();
  info("model_loaded").kv("tensors", 211).kv("path", "/tmp/a b.safetensors").kv("note", "say \"hi\"");
  debug("hidden").kv("x", 1);
  const std::string out = testing::internal::GetCapturedStderr();
  EXPECT_EQ(std::count(out.begin(), out.end(), '\n'), 1) << out;
  EXPECT_NE(out.find(" level=info event=model_loaded tensors=211 path=\"/tmp/a b.safetensors\" note=\"say \\\"hi\\\"\""),
            std::string::npos)
      << out;
  EXPECT_EQ(out.rfind("ts=", 0), 0u) << out;
}

TEST(Log, LevelsFilterAndParse) {
  set_level(parse_level("warn"));
  testing::internal::CaptureStderr();
  info("quiet");
  warn("loud");
  const std::string out = testing::internal::GetCapturedStderr();
  EXPECT_EQ(out.find("quiet"), std::string::npos);
  EXPECT_NE(out.find("level=warn event=loud"), std::string::npos);
  set_level(Level::info);
  RELNWM_EXPECT_THROW_MESSAGE(parse_level("verbose"), Error, "unknown log level 'verbose'");
}

}  // namespace
}  // namespace relnwm::log

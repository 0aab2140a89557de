// The configuration files the project ships (config/, config/demo/) load as the structs their
// commands read, with no unknown key, and validate: a typo in one would otherwise surface only
// when somebody runs it (a real G1's first start, say).
#include <gtest/gtest.h>

#include <filesystem>
#include <string>

#include "engine/core/config.hpp"
#include "engine/world_model.hpp"
#include "server/eval/navigate_eval.hpp"
#include "server/onboard_server.hpp"

namespace relnwm::server {
namespace {

const std::string kConfig = std::string(RELNWM_SOURCE_DIR) + "/config/";

TEST(ShippedConfigs, ServerConfigsLoadAndValidate) {
  for (const char* name : {"default.json", "sim-dds.json", "g1.json"}) {
    SCOPED_TRACE(name);
    ServeConfig c;
    ASSERT_NO_THROW(c = config::from_json<ServeConfig>(config::load_file(kConfig + name), "")) << name;
    EXPECT_NO_THROW(c.validate());
    // the files they name exist (relative paths: to the config file's folder, as serve resolves them)
    for (const std::string& file : {c.model, c.encoder_weights, c.recognition_weights})
      if (!file.empty()) {
        EXPECT_TRUE(std::filesystem::exists(kConfig + file)) << file;
      }
  }
}

TEST(ShippedConfigs, DemoConfigsLoadAndValidate) {
  for (const char* name : {"demo/eval-navigate.json", "demo/eval-navigate-recognition.json"}) {
    SCOPED_TRACE(name);
    NavigateEvalConfig e;
    ASSERT_NO_THROW(e = config::from_json<NavigateEvalConfig>(config::load_file(kConfig + name), ""));
    EXPECT_NO_THROW(e.validate());
  }
  std::vector<std::string> models = {"demo/model.json", "demo/model-concat.json", "demo/model-cnn.json"};
  for (const auto& f : std::filesystem::directory_iterator(kConfig + "demo/sizes")) models.push_back("demo/sizes/" + f.path().filename().string());
  EXPECT_GE(models.size(), 7u);
  for (const auto& name : models) {
    SCOPED_TRACE(name);
    engine::WorldModelConfig m;
    ASSERT_NO_THROW(m = config::from_json<engine::WorldModelConfig>(config::load_file(kConfig + name), ""));
    EXPECT_NO_THROW(m.validate());
  }
}

}  // namespace
}  // namespace relnwm::server

// A small random ViT and world model for the navigator's tests (navigator, service, eval): they
// test the mechanics, not navigation skill, so the networks are tiny and untrained.
#pragma once

#include <cmath>

#include "engine/vit_encoder.hpp"
#include "engine/world_model.hpp"
#include "robot/image_io.hpp"

namespace relnwm::test {

inline engine::VitConfig small_vit() {
  engine::VitConfig c;
  c.embed_dim = 32;
  c.num_heads = 2;
  c.ffn_dim = 64;
  c.depth = 2;
  return c;
}

inline engine::WorldModelConfig small_model() {
  engine::WorldModelConfig c;
  c.state_dim = 32;  // the encoder's width; grid 14, state_pool 2 -> M = 49
  c.dim = 32;
  c.heads = 2;
  c.depth = 1;
  c.tokens = 4;
  c.tl_hidden = 16;
  c.action_dim = 24;
  c.frequencies = 4;
  c.metric_waypoint_spacing = 0.2;
  return c;
}

/// The encoder of seed 1 and the world model of seed 2, all tensors random.
struct SmallNets {
  engine::VitEncoder encoder{small_vit(), engine::init_vit_weights(small_vit(), 1)};
  engine::WorldModel model{small_model(), engine::init_world_model_weights(small_model(), 2, false)};
};

/// A 64x48 image whose content depends on `k` (frames and goals that differ).
inline robot::RgbImage pattern_image(int k) {
  robot::RgbImage im{64, 48, {}};
  for (int y = 0; y < im.height; ++y)
    for (int x = 0; x < im.width; ++x) {
      im.data.push_back(0.5f + 0.5f * std::sin(0.2f * x + 0.7f * k));
      im.data.push_back(0.5f + 0.5f * std::cos(0.15f * y - 0.3f * k));
      im.data.push_back(static_cast<float>((x + y + 5 * k) % 17) / 16.0f);
    }
  return im;
}

}  // namespace relnwm::test

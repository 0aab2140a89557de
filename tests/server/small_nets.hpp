// A small random ViT and world model for the navigator's tests (navigator, service, eval): they
// test the mechanics, not navigation skill, so the networks are tiny and untrained.
#pragma once

#include "engine/vit_encoder.hpp"
#include "engine/world_model.hpp"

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

}  // namespace relnwm::test

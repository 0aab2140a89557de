# relnwm_engine_train: the trainers' libtorch models (the world model, the twin of
# engine/world_model.cpp, and the DINOv3-layout ViT), the world-model trainer that fits a feature
# cache and the encoder trainer that fits posed frames. Only train code and tests include its
# headers (they pull in libtorch).
add_library(relnwm_engine_train world_model_torch.cpp trainer.cpp train_util.cpp vit_torch.cpp encoder_trainer.cpp)
target_link_libraries(relnwm_engine_train PUBLIC relnwm_engine ${TORCH_LIBRARIES})

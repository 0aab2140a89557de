# relnwm_engine_train: the trainer's libtorch world model, the twin of engine/world_model.cpp, and
# the trainer that fits it to a feature cache. Only train code and tests include its headers (they
# pull in libtorch).
add_library(relnwm_engine_train world_model_torch.cpp trainer.cpp)
target_link_libraries(relnwm_engine_train PUBLIC relnwm_engine ${TORCH_LIBRARIES})

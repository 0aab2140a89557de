# relnwm_engine_train: the trainer's libtorch world model, the twin of engine/world_model.cpp.
# Only train code and tests include its header (it pulls in libtorch).
add_library(relnwm_engine_train world_model_torch.cpp)
target_link_libraries(relnwm_engine_train PUBLIC relnwm_engine ${TORCH_LIBRARIES})

# relnwm_core: errors, logging, JSON configuration, planar poses (se2: the robot side needs them
# too). Shared by every module.
add_library(relnwm_core
  core/config.cpp
  core/error.cpp
  core/fault_barrier.cpp
  core/log.cpp
  se2.cpp)
target_link_libraries(relnwm_core PUBLIC relnwm_options nlohmann_json::nlohmann_json)

# relnwm_engine: pure computation on Eigen. No sockets, cameras or OpenCV.
add_library(relnwm_engine
  cem_planner.cpp
  feature_cache.cpp
  float16.cpp
  gemm.cpp
  kernels.cpp
  preprocess.cpp
  safetensors.cpp
  vit_encoder.cpp
  vit_weights.cpp
  world_model.cpp
  world_model_rollout.cpp)
target_link_libraries(relnwm_engine PUBLIC relnwm_core Eigen3::Eigen PRIVATE OpenMP::OpenMP_CXX)
# Random initialisation must give the same numbers everywhere: no fused multiply-add contraction.
set_source_files_properties(vit_weights.cpp world_model.cpp PROPERTIES COMPILE_OPTIONS -ffp-contract=off)

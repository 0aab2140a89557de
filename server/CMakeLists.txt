# relnwm_http: the HTTP + WebSocket server core (Boost.Beast, header-only; Beast stays inside
# server/http/server.cpp so that it compiles once). Depends on relnwm_core only.
add_library(relnwm_http
  http/auth.cpp
  http/token_file.cpp
  http/config.cpp
  http/metrics.cpp
  http/multipart.cpp
  http/openapi.cpp
  http/pacer.cpp
  http/router.cpp
  http/server.cpp
  http/static_files.cpp)
target_link_libraries(relnwm_http PUBLIC relnwm_core PRIVATE Boost::boost Threads::Threads)
if(RELNWM_WITH_TLS)
  target_link_libraries(relnwm_http PRIVATE OpenSSL::SSL OpenSSL::Crypto)
  target_compile_definitions(relnwm_http PRIVATE RELNWM_WITH_TLS=1)
endif()

# relnwm_server: the application and its command line.
add_library(relnwm_server
  cli/args.cpp
  cli/dispatch.cpp
  cli/cmd_bench.cpp
  cli/cmd_bench_navigator.cpp
  cli/cmd_bench_viewers.cpp
  cli/cmd_dataset.cpp
  cli/cmd_encode.cpp
  cli/cmd_eval.cpp
  cli/cmd_eval_arrival.cpp
  cli/cmd_eval_navigate.cpp
  cli/cmd_eval_trajectory.cpp
  cli/cmd_model.cpp
  cli/cmd_plan.cpp
  cli/cmd_serve.cpp
  cli/cmd_sim.cpp
  cli/stop_signals.cpp
  cli/progress.cpp
  eval/trajectory_eval.cpp
  control_lock.cpp
  goal_store.cpp
  image_planner.cpp
  cpus.cpp
  navigator.cpp
  topo_memory.cpp
  navigator_service.cpp
  onboard_server.cpp
  plan_executor.cpp
  recorder.cpp
  foxglove.cpp
  stream_forms.cpp
  replay_link.cpp)
target_link_libraries(relnwm_server PUBLIC relnwm_engine relnwm_robot relnwm_http PRIVATE OpenMP::OpenMP_CXX Boost::boost)
# Without the simulator, `relnwm sim` and `relnwm bench sim` say so.
if(TARGET relnwm_sim)
  target_sources(relnwm_server PRIVATE cli/bench_server.cpp eval/navigate_eval.cpp sim_robot.cpp)
  target_link_libraries(relnwm_server PUBLIC relnwm_sim)
  target_compile_definitions(relnwm_server PRIVATE RELNWM_WITH_SIM=1)
endif()
if(TARGET relnwm_dds)
  target_link_libraries(relnwm_server PUBLIC relnwm_dds)
  target_compile_definitions(relnwm_server PUBLIC RELNWM_WITH_DDS=1)
endif()
if(TARGET relnwm_sim_dds)
  target_link_libraries(relnwm_server PUBLIC relnwm_sim_dds)
endif()
add_executable(relnwm main.cpp)
target_link_libraries(relnwm PRIVATE relnwm_server)
set_target_properties(relnwm PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR})

# relnwm-train: the libtorch commands (train, the libtorch side of bench planner). `relnwm train`
# runs it, so relnwm itself never loads libtorch. The loss plot is drawn here with OpenCV.
if(TARGET relnwm_engine_train)
  add_executable(relnwm-train train_main.cpp cli/cmd_train.cpp cli/cmd_encoder_train.cpp cli/train_plot.cpp
                              cli/cmd_bench_rollouts.cpp)
  target_link_libraries(relnwm-train PRIVATE relnwm_server relnwm_engine_train opencv_core opencv_imgproc
                                             opencv_imgcodecs)
  set_target_properties(relnwm-train PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR})
endif()
string(JOIN " " _arch ${RELNWM_ARCH_FLAGS})
if(_arch STREQUAL "")
  set(_arch "baseline")
endif()
target_compile_definitions(relnwm_server PRIVATE RELNWM_ARCH="${_arch}" RELNWM_SOURCE_CONFIG_DIR="${PROJECT_SOURCE_DIR}/config")

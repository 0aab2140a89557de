find_package(GTest REQUIRED)
include(GoogleTest)

# The product binaries the tests start (RELNWM_BINARY, the DDS probe). In a cross build they run
# through the emulator: a wrapper script each, so that execv() and std::system() work unchanged.
function(relnwm_test_binary out target)
  if(CMAKE_CROSSCOMPILING AND CMAKE_CROSSCOMPILING_EMULATOR)
    list(JOIN CMAKE_CROSSCOMPILING_EMULATOR " " _emu)
    set(_wrapper ${CMAKE_CURRENT_BINARY_DIR}/emulated-${target})
    file(GENERATE OUTPUT ${_wrapper} CONTENT "#!/bin/sh\nexec ${_emu} \"$<TARGET_FILE:${target}>\" \"$@\"\n"
         FILE_PERMISSIONS OWNER_READ OWNER_WRITE OWNER_EXECUTE GROUP_READ GROUP_EXECUTE WORLD_READ WORLD_EXECUTE)
    set(${out} ${_wrapper} PARENT_SCOPE)
  else()
    set(${out} "$<TARGET_FILE:${target}>" PARENT_SCOPE)
  endif()
endfunction()
relnwm_test_binary(RELNWM_TEST_BINARY relnwm)

# One executable per module keeps link time down on two cores; one test file per source file.
# PREFIX names the tests "<prefix>Suite.Test" so that `ctest -R <prefix>` selects a whole executable.
function(relnwm_gtest name)
  cmake_parse_arguments(T "SERIAL" "PREFIX" "SOURCES;LIBS" ${ARGN})
  add_executable(${name} ${T_SOURCES})
  target_link_libraries(${name} PRIVATE ${T_LIBS} GTest::gtest_main GTest::gmock)
  target_compile_definitions(${name} PRIVATE RELNWM_TEST_DATA_DIR="${CMAKE_CURRENT_SOURCE_DIR}/fixtures"
                                             RELNWM_BINARY="${RELNWM_TEST_BINARY}"
                                             RELNWM_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
  # ctest runs two tests at once on two cores: OpenMP workers that spin while they wait would
  # steal the other test's core (docs/design/encoder.md), so they sleep instead.
  set(_serial FALSE)
  if(T_SERIAL)
    set(_serial TRUE)
  endif()
  gtest_discover_tests(${name} TEST_PREFIX "${T_PREFIX}" DISCOVERY_TIMEOUT 120
                       PROPERTIES TIMEOUT 600 ENVIRONMENT OMP_WAIT_POLICY=passive RUN_SERIAL ${_serial} LABELS ${name})
endfunction()

relnwm_gtest(engine_tests
  SOURCES
    engine/reduced_precision_plan_test.cpp
    engine/cem_planner_test.cpp
    engine/config_test.cpp
    engine/feature_cache_test.cpp
    engine/float16_test.cpp
    engine/gemm_test.cpp
    engine/kernels_test.cpp
    engine/log_test.cpp
    engine/preprocess_test.cpp
    engine/rng_test.cpp
    engine/safetensors_test.cpp
    engine/se2_test.cpp
    engine/vit_encoder_test.cpp
    engine/vit_weights_test.cpp
    engine/world_model_rollout_test.cpp
    engine/world_model_test.cpp
  LIBS relnwm_engine)

# Replaces malloc for the whole process to count allocations, so it gets an executable of its own.
relnwm_gtest(engine_alloc_tests
  SOURCES engine/alloc_counter.cpp engine/vit_encoder_alloc_test.cpp engine/world_model_rollout_alloc_test.cpp
  LIBS relnwm_engine)

relnwm_gtest(robot_tests
  SOURCES robot/camera_source_test.cpp robot/gnm_dataset_test.cpp robot/image_io_test.cpp robot/image_probe_test.cpp
          robot/pickle_reader_test.cpp robot/plot_test.cpp
          robot/waypoint_follower_test.cpp robot/safety_filter_test.cpp
  LIBS relnwm_robot relnwm_engine opencv_core opencv_imgcodecs opencv_videoio)

if(RELNWM_WITH_SIM)
  relnwm_gtest(sim_tests PREFIX sim.
    SOURCES robot/sim/explorer_test.cpp robot/sim/map_image_test.cpp robot/sim/occupancy_test.cpp
            robot/sim/simulator_test.cpp robot/sim/view_match_test.cpp robot/sim/world_test.cpp
    LIBS relnwm_sim relnwm_robot relnwm_core)
endif()

# The DDS robot link on loopback, against real processes: `relnwm sim serve-dds` and the probe, a
# reader built from the IDL with Cyclone's C API alone (what unitree_sdk2 or a ROS 2 node receives).
if(TARGET relnwm_dds)
  add_executable(relnwm-dds-probe robot/dds/dds_probe.cpp)
  target_link_libraries(relnwm-dds-probe PRIVATE relnwm_dds_idl CycloneDDS::ddsc nlohmann_json::nlohmann_json)
  relnwm_gtest(dds_tests PREFIX dds.
    SOURCES robot/dds/dds_test.cpp
    LIBS relnwm_dds relnwm_robot opencv_core opencv_imgproc opencv_videoio)
  relnwm_test_binary(_probe relnwm-dds-probe)
  target_compile_definitions(dds_tests PRIVATE RELNWM_DDS_PROBE="${_probe}" RELNWM_WITH_SIM=$<BOOL:${RELNWM_WITH_SIM}>)
  add_dependencies(dds_tests relnwm-dds-probe relnwm)
  if(RELNWM_WITH_SIM)
    # `relnwm serve` with `relnwm sim serve-dds`, end to end. SERIAL: the sim and the planner run in
    # real time; beside another heavy test on two cores plans could outlast the watchdogs.
    relnwm_gtest(serve_dds_tests PREFIX dds. SERIAL
      SOURCES server/serve_dds_test.cpp
      LIBS relnwm_dds relnwm_robot Boost::boost)
    add_dependencies(serve_dds_tests relnwm)
  endif()
  # `relnwm serve` in mode g1, in every build with DDS (the robot's build has no simulator)
  relnwm_gtest(serve_g1_tests PREFIX dds.
    SOURCES server/serve_g1_test.cpp
    LIBS relnwm_core Boost::boost Threads::Threads)
  add_dependencies(serve_g1_tests relnwm)
endif()

# The official weights' reference values; skipped unless the weights and image are provided.
relnwm_gtest(official_weights_tests
  SOURCES engine/vit_encoder_official_test.cpp
  LIBS relnwm_robot relnwm_engine)

# The application's parts below the command line.
set(_server_test_sources server/control_lock_test.cpp server/cpus_test.cpp server/goal_store_test.cpp
    server/image_planner_test.cpp server/navigator_test.cpp server/plan_executor_test.cpp server/recorder_test.cpp
    server/topo_memory_test.cpp)
if(TARGET relnwm_sim)
  list(APPEND _server_test_sources server/navigate_eval_test.cpp server/navigator_service_test.cpp
       server/shipped_configs_test.cpp)
endif()
relnwm_gtest(server_tests
  SOURCES ${_server_test_sources}
  LIBS relnwm_server relnwm_robot relnwm_engine)

# The HTTP + WebSocket server core, against the real server on an ephemeral loopback port.
relnwm_gtest(http_tests PREFIX http.
  SOURCES server/http/auth_test.cpp server/http/config_test.cpp server/http/metrics_test.cpp
          server/http/multipart_test.cpp server/http/openapi_test.cpp server/http/pacer_test.cpp server/http/router_test.cpp
          server/http/server_test.cpp
          server/http/static_files_test.cpp server/http/token_file_test.cpp
  LIBS relnwm_http Boost::boost Threads::Threads)
if(RELNWM_WITH_TLS)
  target_sources(http_tests PRIVATE server/http/tls_test.cpp)
  target_link_libraries(http_tests PRIVATE OpenSSL::SSL OpenSSL::Crypto)
endif()

# The command line, exercised by running the real binary.
relnwm_gtest(cli_tests PREFIX cli.
  SOURCES server/cli_test.cpp server/cmd_dataset_test.cpp server/cmd_eval_arrival_test.cpp server/cmd_eval_navigate_test.cpp server/cmd_eval_test.cpp
          server/trajectory_eval_test.cpp
  LIBS relnwm_server relnwm_robot relnwm_engine)
add_dependencies(cli_tests relnwm)

# `relnwm serve` end to end: the real server process, real HTTP and WebSocket clients.
if(RELNWM_WITH_SIM)
  relnwm_gtest(serve_tests PREFIX serve.
    SOURCES server/serve_test.cpp
    LIBS relnwm_core relnwm_robot Boost::boost Threads::Threads)
  add_dependencies(serve_tests relnwm)
endif()
if(RELNWM_WITH_SIM)
  target_compile_definitions(cli_tests PRIVATE RELNWM_WITH_SIM=1)  # sim snapshot, bench sim
endif()

if(RELNWM_WITH_TRAINER)
  # An independent libtorch implementation of the encoder and the preprocessing, for parity tests
  # and for timing libtorch in `relnwm bench encoder` (which runs relnwm-torch-reference).
  add_library(relnwm_torch_reference reference/torch_dinov3.cpp)
  target_link_libraries(relnwm_torch_reference PUBLIC relnwm_engine ${TORCH_LIBRARIES})
  target_compile_options(relnwm_torch_reference PRIVATE -Wno-unused-parameter)
  add_executable(relnwm-torch-reference reference/torch_reference_main.cpp)
  target_link_libraries(relnwm-torch-reference PRIVATE relnwm_torch_reference)
  set_target_properties(relnwm-torch-reference PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR})

  relnwm_gtest(parity_tests
    SOURCES engine/vit_encoder_parity_test.cpp engine/preprocess_parity_test.cpp
    LIBS relnwm_torch_reference relnwm_engine)

  relnwm_gtest(train_tests SOURCES train/world_model_parity_test.cpp train/trainer_test.cpp
                                   train/encoder_trainer_test.cpp
               LIBS relnwm_engine_train relnwm_engine relnwm_robot)
  add_dependencies(train_tests relnwm relnwm-train)  # the CLI tests run `relnwm train`, `relnwm encoder train`
  add_dependencies(cli_tests relnwm-train)  # bench planner times libtorch through it
endif()

if(RELNWM_FUZZ)
  # Each target compiles the sources under test into the fuzzer itself so that they carry coverage,
  # and runs briefly (a fixed time, a fixed seed) from its committed seed corpus under ASan + UBSan.
  file(MAKE_DIRECTORY ${CMAKE_CURRENT_BINARY_DIR}/fuzz_corpus)
  function(relnwm_fuzz name seconds corpus)
    add_executable(${name} fuzz/${name}.cpp ${ARGN} ${PROJECT_SOURCE_DIR}/engine/core/error.cpp)
    target_link_libraries(${name} PRIVATE relnwm_options nlohmann_json::nlohmann_json)
    target_compile_options(${name} PRIVATE -fsanitize=fuzzer,address,undefined)
    target_link_options(${name} PRIVATE -fsanitize=fuzzer,address,undefined)
    file(MAKE_DIRECTORY ${CMAKE_CURRENT_BINARY_DIR}/fuzz_corpus/${name})
    add_test(NAME ${name}
             COMMAND ${name} -max_total_time=${seconds} -seed=1 -rss_limit_mb=2048 -timeout=10
                     ${CMAKE_CURRENT_BINARY_DIR}/fuzz_corpus/${name} ${CMAKE_CURRENT_SOURCE_DIR}/fuzz/corpus/${corpus})
  endfunction()
  relnwm_fuzz(safetensors_fuzz 30 safetensors ${PROJECT_SOURCE_DIR}/engine/safetensors.cpp ${PROJECT_SOURCE_DIR}/engine/float16.cpp)
  relnwm_fuzz(pickle_fuzz 15 pickle ${PROJECT_SOURCE_DIR}/robot/dataset/pickle_reader.cpp)
  relnwm_fuzz(image_probe_fuzz 15 image ${PROJECT_SOURCE_DIR}/robot/image_probe.cpp)
  relnwm_fuzz(multipart_fuzz 15 multipart ${PROJECT_SOURCE_DIR}/server/http/multipart.cpp)
  relnwm_fuzz(json_fuzz 15 json ${PROJECT_SOURCE_DIR}/server/http/router.cpp)
endif()

# Includes that point up the module graph fail the build's tests.
add_test(NAME layering COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/check_layering.sh)

# The browser UI (web/): unit tests of its pure helpers with node alone, and the end-to-end test
# that drives Debian's Chromium (playwright-core, from tests/web/node_modules: docker/install-deps.sh)
# against the real `relnwm serve` in sim mode. Screenshots land in test-artifacts/web.
find_program(NODE_EXECUTABLE node)
if(NODE_EXECUTABLE)
  add_test(NAME web.unit COMMAND ${NODE_EXECUTABLE} --test ${CMAKE_CURRENT_SOURCE_DIR}/web/topdown.test.mjs
    ${CMAKE_CURRENT_SOURCE_DIR}/web/drive.test.mjs)
  if(RELNWM_WITH_SIM AND EXISTS /usr/bin/chromium)
    add_test(NAME web.e2e COMMAND ${NODE_EXECUTABLE} --test ${CMAKE_CURRENT_SOURCE_DIR}/web/e2e.test.mjs)
    # RUN_SERIAL: the sim renders and encodes in real time; beside another heavy test on two cores
    # the navigator's history ring can starve (about 20 s alone)
    set_tests_properties(web.e2e PROPERTIES TIMEOUT 300 RUN_SERIAL TRUE ENVIRONMENT
      "RELNWM_BINARY=$<TARGET_FILE:relnwm>;RELNWM_ARTIFACTS_DIR=${CMAKE_BINARY_DIR}/test-artifacts/web")
  endif()
endif()

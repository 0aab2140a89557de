# relnwm_server: the application and its command line.
add_library(relnwm_server
  cli/args.cpp
  cli/cmd_bench.cpp
  cli/cmd_encode.cpp)
target_link_libraries(relnwm_server PUBLIC relnwm_engine relnwm_robot PRIVATE OpenMP::OpenMP_CXX)

add_executable(relnwm main.cpp)
target_link_libraries(relnwm PRIVATE relnwm_server)
set_target_properties(relnwm PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR})
string(JOIN " " _arch ${RELNWM_ARCH_FLAGS})
if(_arch STREQUAL "")
  set(_arch "baseline")
endif()
target_compile_definitions(relnwm_server PRIVATE RELNWM_ARCH="${_arch}")

cmake_minimum_required(VERSION 3.25)
project(relnwm VERSION 0.1.0 LANGUAGES CXX)

# ---- build settings -------------------------------------------------------------------------
set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

option(RELNWM_NATIVE "Build for the machine at hand (-march=native); off: a portable baseline" OFF)
option(RELNWM_WERROR "Treat warnings as errors (CI)" OFF)
option(RELNWM_BUILD_TESTS "Build the tests" ON)
option(RELNWM_FUZZ "Build libFuzzer targets (needs clang)" OFF)

# The portable default: x86-64-v3 (AVX2 + FMA) on x86-64, the baseline (NEON) on aarch64.
if(RELNWM_NATIVE)
  set(RELNWM_ARCH_FLAGS -march=native)  # only with RELNWM_NATIVE
elseif(CMAKE_SYSTEM_PROCESSOR MATCHES "x86_64|AMD64")
  set(RELNWM_ARCH_FLAGS -march=x86-64-v3)
else()
  set(RELNWM_ARCH_FLAGS "")
endif()
message(STATUS "relnwm: architecture flags '${RELNWM_ARCH_FLAGS}' (RELNWM_NATIVE=${RELNWM_NATIVE})")

# ccache, when installed (docker/install-deps.sh installs it): the cache lives outside the clone
# (~/.cache/ccache), so a fresh checkout, CI and every build dir (ci, native, fuzz, arm64) rebuild
# from it instead of compiling again.
find_program(RELNWM_CCACHE_PROGRAM ccache)
option(RELNWM_CCACHE "Compile through ccache when it is installed" ON)
if(RELNWM_CCACHE AND RELNWM_CCACHE_PROGRAM AND NOT CMAKE_CXX_COMPILER_LAUNCHER)
  set(CMAKE_CXX_COMPILER_LAUNCHER ${RELNWM_CCACHE_PROGRAM})
  set(CMAKE_C_COMPILER_LAUNCHER ${RELNWM_CCACHE_PROGRAM})
endif()
message(STATUS "relnwm: compiler launcher '${CMAKE_CXX_COMPILER_LAUNCHER}'")

# Every relnwm target links this for flags and warnings.
add_library(relnwm_options INTERFACE)
target_compile_options(relnwm_options INTERFACE ${RELNWM_ARCH_FLAGS} -Wall -Wextra -Wpedantic
                       -Wno-missing-field-initializers $<$<BOOL:${RELNWM_WERROR}>:-Werror>)
target_include_directories(relnwm_options INTERFACE ${PROJECT_SOURCE_DIR})
if(CMAKE_CXX_COMPILER_ID STREQUAL "GNU")
  # GCC 12 false positives: -Wrestrict on std::string concatenation (GCC PR 105651) and
  # -Wmaybe-uninitialized inside its own AVX-512 intrinsics headers when Eigen uses them.
  target_compile_options(relnwm_options INTERFACE -Wno-restrict -Wno-maybe-uninitialized)
endif()

# ---- required dependencies ------------------------------------------------------------------
find_package(Eigen3 3.4 REQUIRED NO_MODULE)
find_package(nlohmann_json 3.10 REQUIRED)
find_package(OpenMP REQUIRED)
find_package(OpenCV REQUIRED COMPONENTS core imgproc imgcodecs videoio features2d calib3d)
find_package(Threads REQUIRED)
find_package(Boost 1.74 REQUIRED)  # header-only: Beast and Asio (server/http)

# ---- optional components: ON when their dependency is found ---------------------------------
find_package(OpenSSL QUIET)
option(RELNWM_WITH_TLS "HTTPS/WSS in the server (OpenSSL)" ${OPENSSL_FOUND})
if(RELNWM_WITH_TLS AND NOT OPENSSL_FOUND)
  message(FATAL_ERROR "RELNWM_WITH_TLS=ON but OpenSSL was not found (apt-get install libssl-dev)")
endif()
message(STATUS "relnwm: TLS (OpenSSL) ${RELNWM_WITH_TLS}")

find_package(Torch QUIET)
option(RELNWM_WITH_TRAINER "Build the libtorch trainer and reference" ${Torch_FOUND})
if(RELNWM_WITH_TRAINER AND NOT Torch_FOUND)
  message(FATAL_ERROR "RELNWM_WITH_TRAINER=ON but libtorch was not found (apt-get install libtorch-dev)")
endif()
message(STATUS "relnwm: trainer (libtorch) ${RELNWM_WITH_TRAINER}")
if(NOT Torch_FOUND)
  message(STATUS "relnwm: libtorch not found, trainer and libtorch reference tests are disabled")
endif()

find_package(mujoco QUIET)
find_library(OSMESA_LIBRARY OSMesa)
if(mujoco_FOUND AND OSMESA_LIBRARY)
  set(_sim_found ON)
else()
  set(_sim_found OFF)
  message(STATUS "relnwm: MuJoCo or OSMesa not found (apt-get install libmujoco-dev libosmesa6-dev): simulator disabled")
endif()
option(RELNWM_WITH_SIM "Build the MuJoCo simulator" ${_sim_found})
if(RELNWM_WITH_SIM AND NOT _sim_found)
  message(FATAL_ERROR "RELNWM_WITH_SIM=ON but MuJoCo/OSMesa were not found")
endif()
message(STATUS "relnwm: simulator (MuJoCo) ${RELNWM_WITH_SIM}")

find_package(CycloneDDS QUIET)
option(RELNWM_WITH_DDS "Build the Cyclone DDS robot interface" ${CycloneDDS_FOUND})
if(RELNWM_WITH_DDS AND NOT CycloneDDS_FOUND)
  message(FATAL_ERROR "RELNWM_WITH_DDS=ON but Cyclone DDS was not found (apt-get install cyclonedds-dev cyclonedds-tools)")
endif()
if(NOT CycloneDDS_FOUND)
  message(STATUS "relnwm: Cyclone DDS not found (apt-get install cyclonedds-dev cyclonedds-tools): DDS disabled")
endif()
message(STATUS "relnwm: robot I/O over DDS (Cyclone) ${RELNWM_WITH_DDS}")
if(RELNWM_WITH_DDS)
  enable_language(C)  # idlc generates C
endif()

# ---- modules (dependencies point one way: engine, robot <- server; engine <- engine/train) ----
add_subdirectory(engine)
add_subdirectory(robot)
if(RELNWM_WITH_TRAINER)
  add_subdirectory(engine/train)
endif()
add_subdirectory(server)

include(cmake/packaging.cmake)

if(RELNWM_BUILD_TESTS)
  enable_testing()
  add_subdirectory(tests)
endif()

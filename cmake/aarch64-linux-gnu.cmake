# Cross build for aarch64 (the G1's Jetson Orin NX) with Debian's cross toolchain
# (crossbuild-essential-arm64) against an arm64 Debian tree of the -dev packages (docker/test-arm64.sh
# makes it with mmdebstrap; multiarch cannot install arm64 OpenCV beside the amd64 one). Tests run
# under qemu-user (CMAKE_CROSSCOMPILING_EMULATOR), so `ctest` works as on x86.
set(CMAKE_SYSTEM_NAME Linux)
set(CMAKE_SYSTEM_PROCESSOR aarch64)
set(CMAKE_C_COMPILER aarch64-linux-gnu-gcc)
set(CMAKE_CXX_COMPILER aarch64-linux-gnu-g++)

set(RELNWM_ARM64_SYSROOT "$ENV{HOME}/.cache/relnwm/arm64-sysroot" CACHE PATH "arm64 Debian tree with the -dev packages")
if(NOT EXISTS "${RELNWM_ARM64_SYSROOT}/usr/include")
  message(FATAL_ERROR "no arm64 tree at ${RELNWM_ARM64_SYSROOT} (docker/test-arm64.sh makes it)")
endif()
set(CMAKE_SYSROOT "${RELNWM_ARM64_SYSROOT}")
set(CMAKE_FIND_ROOT_PATH "${RELNWM_ARM64_SYSROOT}")
set(CMAKE_FIND_ROOT_PATH_MODE_PROGRAM NEVER)  # build tools (idlc) are the host's
set(CMAKE_FIND_ROOT_PATH_MODE_LIBRARY ONLY)
set(CMAKE_FIND_ROOT_PATH_MODE_INCLUDE ONLY)
set(CMAKE_FIND_ROOT_PATH_MODE_PACKAGE ONLY)
set(CMAKE_CROSSCOMPILING_EMULATOR qemu-aarch64 -L "${RELNWM_ARM64_SYSROOT}")

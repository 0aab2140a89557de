# relnwm_sim: the MuJoCo simulator (worlds, physics, headless OSMesa rendering). Only with
# RELNWM_WITH_SIM; MuJoCo's and OSMesa's headers stay inside simulator.cpp.
# Debian's libmujoco-dev 2.2.2 exports an include path that does not exist (/usr/include/libqhull_r/),
# which CMake rejects: keep the exported paths that exist.
get_target_property(_mujoco_includes mujoco::mujoco INTERFACE_INCLUDE_DIRECTORIES)
set(_mujoco_existing "")
foreach(_dir IN LISTS _mujoco_includes)
  if(EXISTS "${_dir}")
    list(APPEND _mujoco_existing "${_dir}")
  endif()
endforeach()
set_target_properties(mujoco::mujoco PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_mujoco_existing}")

add_library(relnwm_sim
  explorer.cpp
  map_image.cpp
  occupancy.cpp
  simulator.cpp
  world.cpp)
target_link_libraries(relnwm_sim PUBLIC relnwm_robot relnwm_core PRIVATE mujoco::mujoco ${OSMESA_LIBRARY})
# The same seed must give the same world text and grid everywhere: no fused multiply-add.
set_source_files_properties(world.cpp occupancy.cpp PROPERTIES COMPILE_OPTIONS -ffp-contract=off)

# relnwm_sim_dds: the simulator as a DDS peer (`relnwm sim serve-dds`).
if(TARGET relnwm_dds)
  add_library(relnwm_sim_dds sim_dds_peer.cpp)
  target_link_libraries(relnwm_sim_dds PUBLIC relnwm_sim relnwm_dds)
endif()

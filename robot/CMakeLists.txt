# relnwm_robot: everything that touches a camera, a robot or a recording. Images enter here.
add_library(relnwm_robot
  camera_source.cpp
  dataset/gnm_dataset.cpp
  dataset/pickle_reader.cpp
  image_io.cpp
  image_probe.cpp
  plot.cpp
  view_match.cpp
  waypoint_follower.cpp
  safety_filter.cpp
  sim/sim_config.cpp
  dds/dds_config.cpp)
target_link_libraries(relnwm_robot PUBLIC relnwm_core Threads::Threads
                      PRIVATE opencv_core opencv_imgproc opencv_imgcodecs opencv_videoio opencv_features2d
                              opencv_calib3d)

# relnwm_dds: the Cyclone DDS robot link (IDL types compiled by idlc at build time, the G1 loco
# client, odometry and camera topics, ROS 2-compatible outputs). Only with RELNWM_WITH_DDS.
if(RELNWM_WITH_DDS)
  file(GLOB _idl CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/dds/idl/*.idl)
  # final extensibility: what idlc 0.10.2 defaults to and what unitree_sdk2's types were built with
  idlc_generate(TARGET relnwm_dds_idl FILES ${_idl} DEFAULT_EXTENSIBILITY final
                INCLUDES ${CMAKE_CURRENT_SOURCE_DIR}/dds/idl)
  add_library(relnwm_dds
    dds/dds.cpp
    dds/dds_link.cpp
    dds/loco_client.cpp
    dds/ros_topics.cpp)
  target_link_libraries(relnwm_dds PUBLIC relnwm_robot CycloneDDS::ddsc Threads::Threads PRIVATE relnwm_dds_idl)
  target_include_directories(relnwm_dds PUBLIC ${CMAKE_CURRENT_BINARY_DIR})  # the generated headers
endif()

if(RELNWM_WITH_SIM)
  add_subdirectory(sim)
endif()

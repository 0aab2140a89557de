# relnwm_robot: everything that touches a camera, a robot or a recording. Images enter here.
add_library(relnwm_robot
  camera_source.cpp
  dataset/gnm_dataset.cpp
  dataset/pickle_reader.cpp
  image_io.cpp
  image_probe.cpp
  plot.cpp)
target_link_libraries(relnwm_robot PUBLIC relnwm_core Threads::Threads
                      PRIVATE opencv_core opencv_imgproc opencv_imgcodecs opencv_videoio)

if(RELNWM_WITH_SIM)
  add_subdirectory(sim)
endif()

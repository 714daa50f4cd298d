# bokeh_calibration: `bokeh fit` -- disc detection (OpenCV), fitting and model
# selection (Ceres).  The only target that links Ceres and OpenCV.
find_package(OpenCV REQUIRED COMPONENTS core imgproc imgcodecs)
find_package(Ceres REQUIRED)
add_library(bokeh_calibration STATIC
  photo.cpp
  detect.cpp
  fit.cpp
  plot.cpp)
target_include_directories(bokeh_calibration PUBLIC ${CMAKE_SOURCE_DIR}/calibration ${OpenCV_INCLUDE_DIRS})
target_link_libraries(bokeh_calibration PUBLIC bokeh_core PRIVATE Ceres::ceres opencv_core opencv_imgproc opencv_imgcodecs)
add_library(bokeh::calibration ALIAS bokeh_calibration)

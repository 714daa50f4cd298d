# bokeh_compare: the comparison harness behind `bokeh compare` (docs/compare.md):
# methods as subprocesses, metrics (OpenCV for SSIM, distance transforms and
# connected components), the report; charts by the embedded plot_report.py.
find_package(OpenCV REQUIRED COMPONENTS core imgproc)

set(PLOT_PY ${CMAKE_CURRENT_SOURCE_DIR}/plot_report.py)
set(PLOT_CPP ${CMAKE_CURRENT_BINARY_DIR}/generated/plot_script.cpp)
add_custom_command(
  OUTPUT ${PLOT_CPP}
  COMMAND ${CMAKE_COMMAND} -E make_directory ${CMAKE_CURRENT_BINARY_DIR}/generated
  COMMAND ${CMAKE_COMMAND} -DIN=${PLOT_PY} -DOUT=${PLOT_CPP} -DNAME=kPlotScript -P
          ${CMAKE_CURRENT_SOURCE_DIR}/embed_script.cmake
  DEPENDS ${PLOT_PY} ${CMAKE_CURRENT_SOURCE_DIR}/embed_script.cmake
  COMMENT "Embedding plot_report.py")

add_library(bokeh_compare STATIC
  metrics.cpp
  process.cpp
  harness.cpp
  report.cpp
  ${PLOT_CPP})
target_include_directories(bokeh_compare SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
target_link_libraries(bokeh_compare PUBLIC bokeh_core PRIVATE opencv_core opencv_imgproc)
add_library(bokeh::compare ALIAS bokeh_compare)

# bokeh-spawn: starts the methods for bokeh compare (src/compare/process.h);
# it sits beside bokeh, where the harness looks for it.
add_executable(bokeh_spawn spawn_main.cpp process.cpp)
target_include_directories(bokeh_spawn PRIVATE ${CMAKE_SOURCE_DIR}/src)
set_target_properties(bokeh_spawn PROPERTIES OUTPUT_NAME bokeh-spawn RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR})
add_dependencies(bokeh_compare bokeh_spawn)

cmake_minimum_required(VERSION 3.20)
project(bokeh VERSION 0.1.0 LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()
# No -ffast-math, no -march=native: the CPU path must match the OpenCL path
# and the build must run on any x86-64.  -ffp-contract=off: no FMA contraction.
set(CMAKE_CXX_FLAGS_RELEASE "-O2")
add_compile_definitions(CL_TARGET_OPENCL_VERSION=120)
add_compile_options(-Wall -Wextra -Wno-unused-parameter -ffp-contract=off)

option(BOKEH_BUILD_TESTS "Build the tests" ON)
option(BOKEH_BUILD_BENCH "Build the benchmarks" ON)
option(BOKEH_CHECK_KERNELS "Compile the OpenCL kernels at build time" ON)
option(BOKEH_BUILD_CALIBRATION "Build bokeh fit (needs OpenCV and Ceres)" ON)

find_package(OpenCL REQUIRED)
find_package(OpenImageIO CONFIG REQUIRED)
find_package(OpenEXR CONFIG REQUIRED)
find_package(nlohmann_json 3.10 REQUIRED)
find_package(Threads REQUIRED)

# kernels: the shared headers spliced into one OpenCL source, embedded
set(KERNEL_FILES ${CMAKE_SOURCE_DIR}/kernels/bokeh_math.h ${CMAKE_SOURCE_DIR}/kernels/bokeh_splat.h
                 ${CMAKE_SOURCE_DIR}/kernels/splat.cl)
set(KERNEL_CPP ${CMAKE_BINARY_DIR}/generated/kernel_source.cpp)
add_custom_command(
  OUTPUT ${KERNEL_CPP}
  COMMAND ${CMAKE_COMMAND} -E make_directory ${CMAKE_BINARY_DIR}/generated
  COMMAND ${CMAKE_COMMAND} -DKDIR=${CMAKE_SOURCE_DIR}/kernels -DOUT=${KERNEL_CPP} -P
          ${CMAKE_SOURCE_DIR}/cmake/embed_kernels.cmake
  DEPENDS ${KERNEL_FILES} ${CMAKE_SOURCE_DIR}/cmake/embed_kernels.cmake
  COMMENT "Embedding OpenCL kernels")
add_library(bokeh_kernels STATIC ${KERNEL_CPP})

add_library(bokeh_core STATIC
  src/core/log.cpp
  src/lens/lens.cpp
  src/image/pass.cpp
  src/cl/cl.cpp
  src/splat/render.cpp
  src/splat/deep.cpp
  src/pipeline/sequence.cpp
  src/pipeline/aov.cpp
  src/pipeline/file_camera.cpp)
target_include_directories(bokeh_core PUBLIC ${CMAKE_SOURCE_DIR}/src ${CMAKE_SOURCE_DIR})
target_link_libraries(bokeh_core PUBLIC OpenCL::OpenCL OpenImageIO::OpenImageIO nlohmann_json::nlohmann_json
                                        Threads::Threads bokeh_kernels)
add_library(bokeh::core ALIAS bokeh_core)

set(BOKEH_CLI_SOURCES src/cli/main.cpp src/cli/args.cpp src/cli/lens_flags.cpp src/cli/render_cmd.cpp)
if(EXISTS ${CMAKE_SOURCE_DIR}/src/trace/CMakeLists.txt)
  add_subdirectory(src/trace)
  list(APPEND BOKEH_CLI_SOURCES src/cli/trace_cmd.cpp)
  set(BOKEH_HAVE_TRACE ON)
else()
  list(APPEND BOKEH_CLI_SOURCES src/cli/trace_stub.cpp)
endif()
if(EXISTS ${CMAKE_SOURCE_DIR}/src/compare/CMakeLists.txt)
  add_subdirectory(src/compare)
  list(APPEND BOKEH_CLI_SOURCES src/cli/compare_cmd.cpp)
  set(BOKEH_HAVE_COMPARE ON)
endif()
if(BOKEH_BUILD_CALIBRATION AND EXISTS ${CMAKE_SOURCE_DIR}/calibration/CMakeLists.txt)
  add_subdirectory(calibration)
  list(APPEND BOKEH_CLI_SOURCES src/cli/fit_cmd.cpp)
  set(BOKEH_HAVE_FIT ON)
endif()
add_executable(bokeh ${BOKEH_CLI_SOURCES})
target_link_libraries(bokeh PRIVATE bokeh_core)
if(BOKEH_HAVE_TRACE)
  target_link_libraries(bokeh PRIVATE bokeh_trace)
endif()
if(BOKEH_HAVE_COMPARE)
  target_link_libraries(bokeh PRIVATE bokeh_compare)
  target_compile_definitions(bokeh PRIVATE BOKEH_HAVE_COMPARE)
endif()
if(BOKEH_HAVE_FIT)
  target_link_libraries(bokeh PRIVATE bokeh_calibration)
  target_compile_definitions(bokeh PRIVATE BOKEH_HAVE_FIT)
endif()

# the kernels must compile: run the checker after building it
# two flat passes (foreground alone, what is behind it) -> a deep EXR (docs/renderer.md, "Deep input")
add_executable(bokeh_deep_merge tools/deep_merge.cpp)
target_link_libraries(bokeh_deep_merge PRIVATE OpenImageIO::OpenImageIO)
add_executable(bokeh_clcheck tools/clcheck.cpp)
target_link_libraries(bokeh_clcheck PRIVATE OpenCL::OpenCL bokeh_kernels)
if(BOKEH_CHECK_KERNELS)
  add_custom_target(check_kernels ALL
    COMMAND bokeh_clcheck
    DEPENDS bokeh_clcheck
    COMMENT "Compiling the OpenCL kernels on the available devices")
endif()

if(BOKEH_BUILD_BENCH)
  add_executable(bench_render bench/bench_render.cpp)
  target_link_libraries(bench_render PRIVATE bokeh_core)
endif()

if(BOKEH_BUILD_TESTS)
  enable_testing()
  add_subdirectory(tests)
endif()

find_package(GTest REQUIRED)
include(GoogleTest)
set(TEST_SOURCES test_lens.cpp test_splat.cpp test_fast.cpp test_io.cpp test_pipeline.cpp)
if(TARGET bokeh_trace)
  list(APPEND TEST_SOURCES test_trace.cpp)
endif()
if(TARGET bokeh_compare)
  list(APPEND TEST_SOURCES test_compare.cpp)
endif()
if(TARGET bokeh_calibration AND TARGET bokeh_trace AND EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/test_fit.cpp)
  list(APPEND TEST_SOURCES test_fit.cpp)
endif()
add_executable(bokeh_tests ${TEST_SOURCES} test_util.cpp)
target_link_libraries(bokeh_tests PRIVATE bokeh_core GTest::gtest GTest::gtest_main)
if(TARGET bokeh_trace)
  target_link_libraries(bokeh_tests PRIVATE bokeh_trace)
endif()
if(TARGET bokeh_compare)
  target_link_libraries(bokeh_tests PRIVATE bokeh_compare)
endif()
if(TARGET bokeh_calibration AND TARGET bokeh_trace)
  target_link_libraries(bokeh_tests PRIVATE bokeh_calibration)
endif()
target_compile_definitions(bokeh_tests PRIVATE BOKEH_EXE="$<TARGET_FILE:bokeh>"
                                               BOKEH_SOURCE_DIR="${CMAKE_SOURCE_DIR}")
add_dependencies(bokeh_tests bokeh)
gtest_discover_tests(bokeh_tests DISCOVERY_TIMEOUT 60 PROPERTIES ENVIRONMENT "POCL_CACHE_DIR=${CMAKE_BINARY_DIR}/pocl-cache")
add_test(NAME kernels_compile COMMAND bokeh_clcheck --require)

# Render farm: a frame range as chunks of a Slurm job array on a one-node
# cluster started on localhost (or the documented stand-in when Slurm cannot
# start), compared bit for bit with one local run (tests/farm/, docs/pipeline.md).
add_test(NAME farm_slurm_chunks
         COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/farm/slurm_chunk_test.sh $<TARGET_FILE:bokeh> ${CMAKE_BINARY_DIR}/farm-test)
set_tests_properties(farm_slurm_chunks PROPERTIES LABELS "farm" SKIP_RETURN_CODE 77 TIMEOUT 600)

# Cross-check of `bokeh trace` against Mitsuba 3 (tests/mitsuba_check.py).
# Runs with .venv/bin/python (scripts/deps.sh installs mitsuba there); without
# mitsuba it exits 77 and CTest reports it skipped, except with CI=true, where
# it fails.  `ctest -LE mitsuba` leaves it out.
if(TARGET bokeh_trace)
  if(EXISTS ${CMAKE_SOURCE_DIR}/.venv/bin/python)
    set(BOKEH_MITSUBA_PYTHON ${CMAKE_SOURCE_DIR}/.venv/bin/python)
  else()
    find_program(BOKEH_MITSUBA_PYTHON NAMES python3 python)
  endif()
  add_test(NAME mitsuba_crosscheck
           COMMAND ${BOKEH_MITSUBA_PYTHON} ${CMAKE_CURRENT_SOURCE_DIR}/mitsuba_check.py --bokeh $<TARGET_FILE:bokeh>)
  set_tests_properties(mitsuba_crosscheck PROPERTIES LABELS "mitsuba" SKIP_RETURN_CODE 77 TIMEOUT 120)
endif()

# One helper registers every unit test (GoogleTest through CTest).
#
# CTest slots: scripts/test runs `ctest -j` with three slots a core, a slot being a third of a
# core, since most process tests wait (on a simulated table's motion, an operator, a watchdog)
# and use about a third of one (35 %, docs/performance.md). A test that keeps a core busy the
# whole time (the Monte Carlo checks, Chromium) says `BUSY`: it takes a core's three slots, so
# no more of them run at once than there are cores.
include(GoogleTest)
set(MAGRIG_BUSY_SLOTS 3)
function(magrig_test name)
  cmake_parse_arguments(T "BUSY" "" "SOURCES;LIBS" ${ARGN})
  add_executable(${name} ${T_SOURCES})
  target_link_libraries(${name} PRIVATE ${T_LIBS} GTest::gtest GTest::gtest_main GTest::gmock)
  # Where the fixtures and the tools under test are, compiled in so a test runs the same from
  # ctest or by hand.
  target_compile_definitions(${name} PRIVATE MAGRIG_SOURCE_DIR="${PROJECT_SOURCE_DIR}"
                                             MAGRIG_BIN_DIR="${CMAKE_BINARY_DIR}/bin")
  if(T_BUSY)
    gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60 PROPERTIES PROCESSORS ${MAGRIG_BUSY_SLOTS})
  else()
    gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60)
  endif()
endfunction()

# One helper registers every unit test (GoogleTest through CTest).
include(GoogleTest)
function(magrig_test name)
  cmake_parse_arguments(T "" "" "SOURCES;LIBS" ${ARGN})
  add_executable(${name} ${T_SOURCES})
  target_link_libraries(${name} PRIVATE ${T_LIBS} GTest::gtest GTest::gtest_main GTest::gmock)
  # Where the fixtures and the tools under test are, compiled in so a test runs the same from
  # ctest or by hand.
  target_compile_definitions(${name} PRIVATE MAGRIG_SOURCE_DIR="${PROJECT_SOURCE_DIR}"
                                             MAGRIG_BIN_DIR="${CMAKE_BINARY_DIR}/bin")
  gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60)
endfunction()

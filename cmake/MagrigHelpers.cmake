# One helper registers every unit test (GoogleTest through CTest).
include(GoogleTest)
function(magrig_test name)
  cmake_parse_arguments(T "" "" "SOURCES;LIBS" ${ARGN})
  add_executable(${name} ${T_SOURCES})
  target_link_libraries(${name} PRIVATE ${T_LIBS} GTest::gtest GTest::gtest_main GTest::gmock)
  gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60
    PROPERTIES ENVIRONMENT "MAGRIG_SOURCE_DIR=${PROJECT_SOURCE_DIR};MAGRIG_BIN_DIR=${CMAKE_BINARY_DIR}/bin")
endfunction()

add_executable(magrig_bench_speed speed.cpp)
target_link_libraries(magrig_bench_speed PRIVATE magrig_calib magrig_sim_physics benchmark::benchmark)
add_executable(magrig_bench_accuracy accuracy.cpp)
target_link_libraries(magrig_bench_accuracy PRIVATE magrig_calib magrig_sim_physics)
# The accuracy figures are a statistical check, not a timing: run them with the tests.
add_test(NAME accuracy_monte_carlo COMMAND magrig_bench_accuracy 500)
set_tests_properties(accuracy_monte_carlo PROPERTIES PROCESSORS ${MAGRIG_BUSY_SLOTS} COST 35
                     LABELS monte_carlo)
# End-to-end figures (runs the simulator and magrigd; not part of the test suite).
add_executable(magrig_bench_daemon daemon_load.cpp)
target_link_libraries(magrig_bench_daemon PRIVATE magrig_cli_commands nlohmann_json::nlohmann_json)
target_compile_definitions(magrig_bench_daemon PRIVATE MAGRIG_SOURCE_DIR="${PROJECT_SOURCE_DIR}" MAGRIG_BIN_DIR="${CMAKE_BINARY_DIR}/bin")
add_dependencies(magrig_bench_daemon magrigd magrig-sim)
# Scale of `magrigctl fit` from CSV (10⁶ readings; not part of the test suite).
add_executable(magrig_bench_fit_scale fit_scale.cpp)
target_link_libraries(magrig_bench_fit_scale PRIVATE magrig_sim_physics)
target_compile_definitions(magrig_bench_fit_scale PRIVATE MAGRIG_BIN_DIR="${CMAKE_BINARY_DIR}/bin")
add_dependencies(magrig_bench_fit_scale magrigctl)
# A fixture of four sensors against each alone (issue 26; not part of the test suite).
add_executable(magrig_bench_fixture fixture_throughput.cpp)
target_link_libraries(magrig_bench_fixture PRIVATE magrig_cli_commands nlohmann_json::nlohmann_json)
target_compile_definitions(magrig_bench_fixture PRIVATE MAGRIG_SOURCE_DIR="${PROJECT_SOURCE_DIR}" MAGRIG_BIN_DIR="${CMAKE_BINARY_DIR}/bin")
add_dependencies(magrig_bench_fixture magrigd magrig-sim)
# Replication to a real PostgreSQL (issue 27; not part of the test suite).
add_executable(magrig_bench_fleet fleet_replication.cpp)
target_link_libraries(magrig_bench_fleet PRIVATE magrig_daemon GTest::gtest)
target_compile_definitions(magrig_bench_fleet PRIVATE MAGRIG_SOURCE_DIR="${PROJECT_SOURCE_DIR}" MAGRIG_BIN_DIR="${CMAKE_BINARY_DIR}/bin")

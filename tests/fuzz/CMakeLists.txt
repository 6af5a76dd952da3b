# libFuzzer harnesses for every parser of outside input (clang only: cmake -DMAGRIG_FUZZ=ON with
# CMAKE_CXX_COMPILER=clang++). Each harness compiles just the sources it exercises, so this build
# stays small; scripts/fuzz runs each for a bounded time from the seed corpus in corpus/NAME.
find_package(PkgConfig REQUIRED)
pkg_check_modules(MODBUS REQUIRED IMPORTED_TARGET libmodbus)
find_package(Boost 1.74 REQUIRED)
find_package(PostgreSQL REQUIRED)

set(FUZZ_FLAGS -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=all)
add_library(magrig_fuzz_drivers OBJECT
  ${PROJECT_SOURCE_DIR}/drivers/hmr2300_codec.cpp ${PROJECT_SOURCE_DIR}/drivers/modbus_turntable.cpp
  ${PROJECT_SOURCE_DIR}/drivers/byte_link.cpp ${PROJECT_SOURCE_DIR}/drivers/hmr2300.cpp
  ${PROJECT_SOURCE_DIR}/drivers/ascii_line.cpp ${PROJECT_SOURCE_DIR}/calib/attitude.cpp
  ${PROJECT_SOURCE_DIR}/drivers/registry.cpp ${PROJECT_SOURCE_DIR}/drivers/modbus_turntable_config.cpp
  ${PROJECT_SOURCE_DIR}/drivers/motion_supervisor.cpp ${PROJECT_SOURCE_DIR}/drivers/acutrol_turntable.cpp
  ${PROJECT_SOURCE_DIR}/drivers/acutrol_turntable_config.cpp
  ${PROJECT_SOURCE_DIR}/drivers/hmr2300_config.cpp ${PROJECT_SOURCE_DIR}/drivers/ascii_line_config.cpp
  ${PROJECT_SOURCE_DIR}/protocol/json_reader.cpp
  ${PROJECT_SOURCE_DIR}/fleet/pg.cpp)  # the configuration checks replication's conninfo with libpq
target_include_directories(magrig_fuzz_drivers PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(magrig_fuzz_drivers PUBLIC Eigen3::Eigen Boost::headers PkgConfig::MODBUS
                                                 nlohmann_json::nlohmann_json PostgreSQL::PostgreSQL)
target_compile_options(magrig_fuzz_drivers PRIVATE -fsanitize=fuzzer-no-link,address,undefined)

add_custom_target(magrig_fuzzers)
function(magrig_fuzzer name)
  add_executable(fuzz_${name} fuzz_${name}.cpp ${ARGN})
  target_include_directories(fuzz_${name} PRIVATE ${PROJECT_SOURCE_DIR})
  target_link_libraries(fuzz_${name} PRIVATE magrig_fuzz_drivers)
  target_compile_options(fuzz_${name} PRIVATE ${FUZZ_FLAGS})
  target_link_options(fuzz_${name} PRIVATE ${FUZZ_FLAGS})
  add_dependencies(magrig_fuzzers fuzz_${name})
endfunction()

magrig_fuzzer(api_request ${PROJECT_SOURCE_DIR}/protocol/api.cpp)
magrig_fuzzer(config ${PROJECT_SOURCE_DIR}/config/daemon_config.cpp)
magrig_fuzzer(hmr2300)
magrig_fuzzer(ascii_line)
# The ACUTROL driver against a controller answering anything (its own TCP peer in the harness).
magrig_fuzzer(acutrol)
magrig_fuzzer(sample_csv ${PROJECT_SOURCE_DIR}/calib/sample_csv.cpp)
# Job specs plan attitudes ({"plan": …}): the planner, its order and the Cramér–Rao bound come
# with it (their models are Ceres' Jets, headers only). That numeric code is built plain (-O2, no
# sanitizers, no coverage): what is fuzzed is the parser, the planner is run under ASan+UBSan by
# the tests, and instrumented it took 11 s for the default adaptive start plan and 110 s for a
# 100-pose vector plan (the harness' timeout is 10 s) instead of 0.7 s and 3.6 s.
add_library(magrig_fuzz_planner OBJECT
  ${PROJECT_SOURCE_DIR}/calib/pose_planning.cpp ${PROJECT_SOURCE_DIR}/calib/pose_planner.cpp
  ${PROJECT_SOURCE_DIR}/calib/pose_order.cpp ${PROJECT_SOURCE_DIR}/calib/cramer_rao.cpp
  ${PROJECT_SOURCE_DIR}/calib/schedule_forecast.cpp)
target_include_directories(magrig_fuzz_planner PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(magrig_fuzz_planner PUBLIC Eigen3::Eigen Ceres::ceres)
target_compile_options(magrig_fuzz_planner PRIVATE -O2)
magrig_fuzzer(job_spec ${PROJECT_SOURCE_DIR}/daemon/job_spec.cpp
              ${PROJECT_SOURCE_DIR}/daemon/session_time.cpp
              ${PROJECT_SOURCE_DIR}/protocol/plan_json.cpp
              ${PROJECT_SOURCE_DIR}/protocol/attitude_json.cpp
              ${PROJECT_SOURCE_DIR}/config/daemon_config.cpp)
target_link_libraries(fuzz_job_spec PRIVATE magrig_fuzz_planner)
# magrigctl's side: its reading of replies and events from an untrusted server, through the
# commands that print them.
magrig_fuzzer(client_reply ${PROJECT_SOURCE_DIR}/cli/api_client.cpp
              ${PROJECT_SOURCE_DIR}/cli/daemon_commands.cpp ${PROJECT_SOURCE_DIR}/cli/reply_text.cpp
              ${PROJECT_SOURCE_DIR}/cli/calibration_command.cpp
              ${PROJECT_SOURCE_DIR}/cli/plan_command.cpp
              ${PROJECT_SOURCE_DIR}/protocol/calibration_formats.cpp
              ${PROJECT_SOURCE_DIR}/protocol/plan_json.cpp ${PROJECT_SOURCE_DIR}/calib/sample_csv.cpp
              ${PROJECT_SOURCE_DIR}/protocol/attitude_json.cpp
              ${PROJECT_SOURCE_DIR}/calib/polar.cpp)
target_link_libraries(fuzz_client_reply PRIVATE magrig_fuzz_planner)

magrig_test(calib_tests BUSY
  SOURCES attitude_test.cpp direct_fit_test.cpp calibration_test.cpp cramer_rao_test.cpp robust_fit_test.cpp subset_search_test.cpp
          compensation_test.cpp models_test.cpp fit_summary_test.cpp sample_csv_test.cpp
          pose_grouping_test.cpp seed_tables_test.cpp pose_planner_test.cpp pose_order_test.cpp
          adaptive_design_test.cpp model_jacobian_test.cpp mount_presets_test.cpp
          mount_estimate_test.cpp
  LIBS magrig_calib magrig_sim_physics magrig_protocol)

# The command-line tools, run as processes.
magrig_test(cli_tests
  SOURCES cli_fit_test.cpp docs_test.cpp calibration_formats_test.cpp hostile_server_test.cpp
  LIBS magrig_cli_commands nlohmann_json::nlohmann_json)
add_dependencies(cli_tests magrigctl magrig-sim magrigd)
# The C header export is compiled as firmware compiles it, with the compiler that built us.
target_compile_definitions(cli_tests PRIVATE MAGRIG_CXX="${CMAKE_CXX_COMPILER}")

magrig_test(driver_tests
  SOURCES hmr2300_codec_test.cpp turntable_driver_test.cpp magnetometer_driver_test.cpp
          ascii_line_test.cpp acutrol_driver_test.cpp
  LIBS magrig_drivers nlohmann_json::nlohmann_json)
add_dependencies(driver_tests magrig-sim)

# In-process, no device opened: configuration through the driver registry, and the motion
# supervisor against a fake port.
magrig_test(config_tests
  SOURCES driver_registry_test.cpp motion_supervisor_test.cpp
  LIBS magrig_config magrig_drivers nlohmann_json::nlohmann_json)
# Outside drivers/ and sim/ nothing names a driver (their names read from drivers/registry.cpp).
add_test(NAME DriverRegistry.NoSourceOutsideDriversNamesADriver
         COMMAND python3 ${CMAKE_CURRENT_SOURCE_DIR}/check_driver_names.py ${PROJECT_SOURCE_DIR})

# The job runner in-process (fake devices, a temporary store, a clock the tests control), and
# the API's command table against docs/api.md.
magrig_test(runner_tests
  SOURCES runner_test.cpp commands_test.cpp messages_test.cpp
  LIBS magrig_daemon magrig_cli_commands magrig_sim_physics nlohmann_json::nlohmann_json)

magrig_test(interop_tests
  SOURCES interop_test.cpp
  LIBS magrig_config magrig_drivers nlohmann_json::nlohmann_json)
add_dependencies(interop_tests magrig-sim)

magrig_test(daemon_tests
  SOURCES daemon_test.cpp daemon_robustness_test.cpp access_test.cpp torture_test.cpp faults_test.cpp
          pose_statistics_test.cpp store_faults_test.cpp store_test.cpp job_spec_test.cpp keepalive_test.cpp hostile_test.cpp
          planning_test.cpp worker_test.cpp
  LIBS magrig_daemon magrig_cli_commands nlohmann_json::nlohmann_json)
add_dependencies(daemon_tests magrigd magrigctl magrig-sim)

magrig_test(lifecycle_tests
  SOURCES lifecycle_test.cpp fixture_test.cpp
  LIBS magrig_daemon magrig_cli_commands magrig_sim_physics nlohmann_json::nlohmann_json)
add_dependencies(lifecycle_tests magrigd magrigctl magrig-sim)

magrig_test(systemd_tests
  SOURCES systemd_test.cpp journal_test.cpp
  LIBS magrig_cli_commands nlohmann_json::nlohmann_json)
add_dependencies(systemd_tests magrigd magrig-sim)

# The calibration report in a real browser (Debian's chromium, headless).
magrig_test(report_tests BUSY
  SOURCES report_test.cpp
  LIBS magrig_report magrig_cli_commands nlohmann_json::nlohmann_json)
add_dependencies(report_tests magrigd magrigctl magrig-sim)

# The Python client (python/magrig) against a real daemon, and installed with pip.
add_test(NAME Python.ClientAgainstDaemon
         COMMAND python3 -m unittest -v test_client
         WORKING_DIRECTORY ${PROJECT_SOURCE_DIR}/tests/python)
set_tests_properties(Python.ClientAgainstDaemon PROPERTIES
  ENVIRONMENT "PYTHONPATH=${PROJECT_SOURCE_DIR}/python;MAGRIG_BIN_DIR=${CMAKE_BINARY_DIR}/bin;MAGRIG_SOURCE_DIR=${PROJECT_SOURCE_DIR};PYTHONDONTWRITEBYTECODE=1"
  TIMEOUT 600)
# The Python client against a fake server sending what magrigd never would (no daemon needed).
add_test(NAME Python.ClientAgainstHostileServer
         COMMAND python3 -m unittest -v test_hostile_server
         WORKING_DIRECTORY ${PROJECT_SOURCE_DIR}/tests/python)
set_tests_properties(Python.ClientAgainstHostileServer PROPERTIES
  ENVIRONMENT "PYTHONPATH=${PROJECT_SOURCE_DIR}/python;PYTHONDONTWRITEBYTECODE=1" TIMEOUT 300)
add_test(NAME Python.PipInstall
         COMMAND ${PROJECT_SOURCE_DIR}/tests/python/pip_install.sh ${PROJECT_SOURCE_DIR})

# Which tests take a core's slots, and which start first (tests/test_scheduling.cmake.in): set once
# ctest has read the discovered tests (the file is included after gtest_discover_tests' own).
configure_file(test_scheduling.cmake.in test_scheduling.cmake @ONLY)
set_property(DIRECTORY APPEND PROPERTY TEST_INCLUDE_FILES
             ${CMAKE_CURRENT_BINARY_DIR}/test_scheduling.cmake)
add_test(NAME TestScheduling.EveryNamedTestExistsAndHasItsProperty
         COMMAND python3 ${CMAKE_CURRENT_SOURCE_DIR}/check_test_scheduling.py ${PROJECT_SOURCE_DIR}
                 ${CMAKE_BINARY_DIR})

# The fleet's PostgreSQL: a real server from initdb (tests/postgres_server.hpp), in-process
# replication from a real store.
magrig_test(fleet_tests
  SOURCES fleet_test.cpp fleet_process_test.cpp
  LIBS magrig_daemon magrig_fleet magrig_cli_commands nlohmann_json::nlohmann_json)
add_dependencies(fleet_tests magrigd magrigctl magrig-sim)

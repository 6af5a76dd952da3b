# Physics shared by magrig-sim and the tests' synthetic data (no wire formats here).
add_library(magrig_sim_physics physics.cpp turntable_model.cpp)
target_link_libraries(magrig_sim_physics PUBLIC magrig_calib)

# The simulator's servers: its own wire encoding, independent of drivers/.
find_package(PkgConfig REQUIRED)
pkg_check_modules(SIM_MODBUS REQUIRED IMPORTED_TARGET libmodbus)
add_executable(magrig-sim magrig_sim.cpp rig_server.cpp fixture_instrument.cpp acutrol_emulator.cpp instruments.cpp hmr2300_emulator.cpp
  ascii_line_emulator.cpp)
target_link_libraries(magrig-sim PRIVATE magrig_sim_physics CLI11::CLI11 nlohmann_json::nlohmann_json PkgConfig::SIM_MODBUS)
install(TARGETS magrig-sim RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})

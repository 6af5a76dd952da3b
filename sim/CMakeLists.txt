# Physics shared by magrig-sim and the tests' synthetic data (no wire formats here).
add_library(magrig_sim_physics physics.cpp)
target_link_libraries(magrig_sim_physics PUBLIC magrig_calib)
add_executable(magrig-sim magrig_sim.cpp)
target_link_libraries(magrig-sim PRIVATE magrig_sim_physics CLI11::CLI11 nlohmann_json::nlohmann_json)
install(TARGETS magrig-sim RUNTIME DESTINATION bin)

# Physics shared by magrig-sim and the tests' synthetic data (no wire formats here).
add_library(magrig_sim_physics physics.cpp)
target_link_libraries(magrig_sim_physics PUBLIC magrig_calib)

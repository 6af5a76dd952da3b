add_executable(magrig_bench_speed speed.cpp)
target_link_libraries(magrig_bench_speed PRIVATE magrig_calib magrig_sim_physics benchmark::benchmark)
add_executable(magrig_bench_accuracy accuracy.cpp)
target_link_libraries(magrig_bench_accuracy PRIVATE magrig_calib magrig_sim_physics)
# The accuracy figures are a statistical check, not a timing: run them with the tests.
add_test(NAME accuracy_monte_carlo COMMAND magrig_bench_accuracy 500)

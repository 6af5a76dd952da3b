add_library(magrig_cli_commands fit_command.cpp plan_command.cpp calibration_command.cpp api_client.cpp
            reply_text.cpp daemon_commands.cpp fleet_command.cpp)
target_link_libraries(magrig_cli_commands PUBLIC magrig_calib magrig_protocol magrig_fleet)
add_executable(magrigctl magrigctl.cpp)
target_link_libraries(magrigctl PRIVATE magrig_cli_commands CLI11::CLI11)
install(TARGETS magrigctl RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})

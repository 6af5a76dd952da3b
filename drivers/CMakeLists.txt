find_package(PkgConfig REQUIRED)
pkg_check_modules(MODBUS REQUIRED IMPORTED_TARGET libmodbus)
find_package(Boost 1.74 REQUIRED)
add_library(magrig_drivers registry.cpp motion_supervisor.cpp hmr2300_codec.cpp modbus_turntable.cpp
  modbus_turntable_config.cpp byte_link.cpp hmr2300.cpp hmr2300_config.cpp ascii_line.cpp
  ascii_line_config.cpp acutrol_turntable.cpp acutrol_turntable_config.cpp)
target_link_libraries(magrig_drivers PUBLIC magrig_calib magrig_protocol PRIVATE PkgConfig::MODBUS Boost::headers)

find_package(Boost 1.74 REQUIRED)
find_package(spdlog REQUIRED)
find_package(SQLite3 REQUIRED)
find_package(prometheus-cpp CONFIG REQUIRED)
find_package(PkgConfig REQUIRED)
pkg_check_modules(SYSTEMD REQUIRED IMPORTED_TARGET libsystemd)
add_library(magrig_daemon access.cpp store.cpp job_spec.cpp runner.cpp runner_devices.cpp measure_pose.cpp sensor_sampler.cpp fit_report.cpp keepalive.cpp instance_lock.cpp api_server.cpp daemon.cpp commands.cpp service_manager.cpp journal_log.cpp session_time.cpp plan_request.cpp adaptive_session.cpp replicator.cpp metrics.cpp)
target_link_libraries(magrig_daemon PUBLIC magrig_config magrig_protocol magrig_report magrig_drivers magrig_fleet spdlog::spdlog SQLite::SQLite3 prometheus-cpp::core Boost::headers PkgConfig::SYSTEMD)
add_executable(magrigd magrigd.cpp)
target_link_libraries(magrigd PRIVATE magrig_daemon CLI11::CLI11)
# The configuration's directory from GNUInstallDirs: /etc for the prefix /usr, PREFIX/etc else;
# magrigd's default --config, the unit's paths and the configuration's schedules_dir follow it.
# The prefix is chosen when configuring (cmake -DCMAKE_INSTALL_PREFIX=/usr); DESTDIR stages it.
target_compile_definitions(magrigd PRIVATE
  MAGRIG_SYSCONFDIR="${CMAKE_INSTALL_FULL_SYSCONFDIR}")
install(TARGETS magrigd RUNTIME DESTINATION ${CMAKE_INSTALL_SBINDIR})

# The unit as shipped (systemd/magrigd.service) is for the prefix /usr; an install elsewhere gets
# its own paths written in.
file(READ ${PROJECT_SOURCE_DIR}/systemd/magrigd.service MAGRIG_UNIT)
string(REPLACE "/usr/sbin/magrigd" "${CMAKE_INSTALL_FULL_SBINDIR}/magrigd" MAGRIG_UNIT "${MAGRIG_UNIT}")
string(REPLACE "/etc/magrigd/" "${CMAKE_INSTALL_FULL_SYSCONFDIR}/magrigd/" MAGRIG_UNIT "${MAGRIG_UNIT}")
file(WRITE ${CMAKE_BINARY_DIR}/systemd/magrigd.service "${MAGRIG_UNIT}")
file(READ ${PROJECT_SOURCE_DIR}/config/magrigd.json MAGRIG_CONFIG)
string(REPLACE "/etc/magrigd/" "${CMAKE_INSTALL_FULL_SYSCONFDIR}/magrigd/" MAGRIG_CONFIG "${MAGRIG_CONFIG}")
file(WRITE ${CMAKE_BINARY_DIR}/config/magrigd.json "${MAGRIG_CONFIG}")
install(FILES ${CMAKE_BINARY_DIR}/systemd/magrigd.service ${PROJECT_SOURCE_DIR}/systemd/magrigd.socket
        DESTINATION lib/systemd/system)
install(FILES ${PROJECT_SOURCE_DIR}/systemd/magrig.sysusers DESTINATION lib/sysusers.d RENAME magrig.conf)
install(FILES ${PROJECT_SOURCE_DIR}/systemd/magrig.tmpfiles DESTINATION lib/tmpfiles.d RENAME magrig.conf)
# Never over an edited configuration: an existing magrigd.json stays, the new default goes beside
# it as magrigd.json.dist (as dpkg does with .dpkg-dist).
install(CODE "
  set(dest \"${CMAKE_INSTALL_FULL_SYSCONFDIR}/magrigd\")  # file(INSTALL) adds DESTDIR itself
  set(staged \"\$ENV{DESTDIR}\${dest}\")
  if(EXISTS \"\${staged}/magrigd.json\")
    file(READ \"\${staged}/magrigd.json\" installed)
    file(READ \"${CMAKE_BINARY_DIR}/config/magrigd.json\" shipped)
    if(NOT installed STREQUAL shipped)
      message(STATUS \"Keeping the edited \${staged}/magrigd.json; the default is magrigd.json.dist\")
      file(INSTALL \"${CMAKE_BINARY_DIR}/config/magrigd.json\" DESTINATION \"\${dest}\" RENAME magrigd.json.dist)
      return()
    endif()
  endif()
  file(INSTALL \"${CMAKE_BINARY_DIR}/config/magrigd.json\" DESTINATION \"\${dest}\")
")
install(DIRECTORY ${PROJECT_SOURCE_DIR}/config/schedules DESTINATION ${CMAKE_INSTALL_FULL_SYSCONFDIR}/magrigd)

# The Debian package (CPack's DEB generator): `cpack -G DEB` in a build configured with
# -DCMAKE_INSTALL_PREFIX=/usr (scripts/package builds one and tests it in a fresh Debian root).
# Binaries in /usr/sbin and /usr/bin, units, sysusers and tmpfiles, man pages and completion,
# the Python client; /etc/magrigd as conffiles; maintainer scripts in packaging/debian.
set(CPACK_GENERATOR DEB)
set(CPACK_PACKAGE_NAME magrig)
set(CPACK_PACKAGE_VERSION ${PROJECT_VERSION})
set(CPACK_PACKAGE_CONTACT "magrig maintainers <magrig@localhost>")
set(CPACK_PACKAGE_DESCRIPTION_SUMMARY "magnetometer calibration rig controller (daemon, client, simulator)")
set(CPACK_PACKAGE_DESCRIPTION
    "magrigd drives a non-magnetic turntable over Modbus, samples a three-axis magnetometer, runs\n calibration jobs without and with iron, fits and stores everything and serves a JSON API;\n magrigctl is its client, magrig-sim a simulator of the rig.")
set(CPACK_DEBIAN_FILE_NAME DEB-DEFAULT)
set(CPACK_DEBIAN_PACKAGE_SECTION science)
set(CPACK_DEBIAN_PACKAGE_SHLIBDEPS ON)  # the libraries' packages, from dpkg-shlibdeps
# systemd: sysusers and tmpfiles in postinst, the units. procps: /bin/kill, the unit's
# ExecReload (a minbase system has none: found by scripts/package's fresh root).
set(CPACK_DEBIAN_PACKAGE_DEPENDS "systemd, procps")
set(CPACK_DEBIAN_PACKAGE_RECOMMENDS "libjs-three, python3")
set(CPACK_DEBIAN_PACKAGE_SUGGESTS "chromium")
# Everything under /etc/magrigd is the administrator's once installed: dpkg keeps an edited file.
set(conffiles ${CMAKE_BINARY_DIR}/packaging/conffiles)
file(GLOB schedules RELATIVE ${PROJECT_SOURCE_DIR}/config/schedules ${PROJECT_SOURCE_DIR}/config/schedules/*.json)
set(lines "${CMAKE_INSTALL_FULL_SYSCONFDIR}/magrigd/magrigd.json\n")
foreach(s ${schedules})
  string(APPEND lines "${CMAKE_INSTALL_FULL_SYSCONFDIR}/magrigd/schedules/${s}\n")
endforeach()
file(WRITE ${conffiles} "${lines}")
set(CPACK_DEBIAN_PACKAGE_CONTROL_EXTRA
    ${conffiles}
    ${PROJECT_SOURCE_DIR}/packaging/debian/postinst
    ${PROJECT_SOURCE_DIR}/packaging/debian/prerm
    ${PROJECT_SOURCE_DIR}/packaging/debian/postrm)
set(CPACK_DEBIAN_PACKAGE_CONTROL_STRICT_PERMISSION ON)
include(CPack)

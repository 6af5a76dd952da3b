cmake_minimum_required(VERSION 3.25)
project(magrig VERSION 0.1.0 LANGUAGES CXX)

# Layout (design card; dependencies point one way, no cycles):
#   calib/    pure calibration math (no I/O, no threads)     <- depends on nothing of ours
#   protocol/ JSON API messages                             <- calib
#   drivers/  turntable and magnetometer drivers            <- calib (types only)
#   config/   configuration loading and validation          <- calib, protocol
#   fleet/    the lab's PostgreSQL (libpq): schema, replication, queries <- protocol
#   daemon/   magrigd                                       <- everything above
#   report/   the calibration report (HTML, SVG, three.js)  <- calib
#   cli/      magrigctl                                     <- calib, protocol, fleet
#   sim/      magrig-sim (shares no wire-format code with drivers/)
#   systemd/ units · tests/ · bench/ · docs/

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE RelWithDebInfo)
endif()
include(GNUInstallDirs)

option(MAGRIG_SANITIZE "Build with AddressSanitizer and UndefinedBehaviorSanitizer" OFF)
option(MAGRIG_BENCH "Build the benchmarks in bench/" ON)
option(MAGRIG_FUZZ "Build only the libFuzzer harnesses in tests/fuzz (needs clang++)" OFF)

option(MAGRIG_WERROR "Treat warnings as errors (CI and scripts/test turn it on; never a user's build)" OFF)
add_compile_options(-Wall -Wextra)
if(MAGRIG_WERROR)
  add_compile_options(-Werror)
endif()
# No Asio coroutines here; Boost 1.74's awaitable.hpp also misses <utility> under C++20.
add_compile_definitions(BOOST_ASIO_DISABLE_CO_AWAIT)
if(MAGRIG_SANITIZE)
  # Not UBSan's vptr check: it probes memory through a pipe, so with the descriptors exhausted
  # (a test does that on purpose) it reports valid objects as invalid.
  add_compile_options(-fsanitize=address,undefined -fno-sanitize=vptr -fno-omit-frame-pointer
                      -fno-sanitize-recover=all)
  # GCC 12 reports false maybe-uninitialized warnings inside libstdc++ (std::regex, std::function)
  # when instrumenting; the normal build keeps the warning.
  if(CMAKE_CXX_COMPILER_ID STREQUAL "GNU")
    add_compile_options(-Wno-maybe-uninitialized)
  endif()
  add_link_options(-fsanitize=address,undefined -fno-sanitize=vptr)
endif()

set(CMAKE_RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)

find_package(Eigen3 3.3 REQUIRED NO_MODULE)
find_package(Ceres REQUIRED)
find_package(nlohmann_json 3.10 REQUIRED)
find_package(CLI11 REQUIRED)
find_package(GTest REQUIRED)

if(MAGRIG_FUZZ)
  if(NOT CMAKE_CXX_COMPILER_ID MATCHES "Clang")
    message(FATAL_ERROR "MAGRIG_FUZZ needs clang++ (libFuzzer): -DCMAKE_CXX_COMPILER=clang++")
  endif()
  add_subdirectory(tests/fuzz)
  return()
endif()

include(cmake/MagrigHelpers.cmake)
enable_testing()

add_subdirectory(calib)
add_subdirectory(protocol)
add_subdirectory(report)
add_subdirectory(drivers)
add_subdirectory(config)
add_subdirectory(fleet)
add_subdirectory(daemon)
add_subdirectory(cli)
add_subdirectory(sim)
add_subdirectory(tests)

# Man pages from the programs' real --help (help2man) and docs/configuration.md, and bash
# completion from magrigctl's --help (scripts/manpages.py): nothing written twice by hand.
find_program(MAGRIG_HELP2MAN help2man)
find_package(Python3 COMPONENTS Interpreter)
if(MAGRIG_HELP2MAN AND Python3_FOUND)
  set(man ${CMAKE_BINARY_DIR}/man)
  set(gen ${PROJECT_SOURCE_DIR}/scripts/manpages.py)
  set(h2m ${MAGRIG_HELP2MAN} --locale=C.UTF-8 --no-info --no-discard-stderr)
  add_custom_command(OUTPUT ${man}/magrigctl-commands.h2m
    COMMAND ${CMAKE_COMMAND} -E make_directory ${man}
    COMMAND ${Python3_EXECUTABLE} ${gen} commands $<TARGET_FILE:magrigctl> ${man}/magrigctl-commands.h2m
    DEPENDS magrigctl ${gen} VERBATIM)
  add_custom_command(OUTPUT ${man}/magrigctl.1
    COMMAND ${h2m} --section=1 "--name=magnetometer calibration rig client"
            --include=${PROJECT_SOURCE_DIR}/docs/man/magrigctl.h2m
            --include=${man}/magrigctl-commands.h2m --output=${man}/magrigctl.1
            $<TARGET_FILE:magrigctl>
    DEPENDS magrigctl ${man}/magrigctl-commands.h2m docs/man/magrigctl.h2m VERBATIM)
  add_custom_command(OUTPUT ${man}/magrigd.8
    COMMAND ${CMAKE_COMMAND} -E make_directory ${man}
    COMMAND ${h2m} --section=8 "--name=magnetometer calibration rig daemon"
            --include=${PROJECT_SOURCE_DIR}/docs/man/magrigd.h2m --output=${man}/magrigd.8
            $<TARGET_FILE:magrigd>
    DEPENDS magrigd docs/man/magrigd.h2m VERBATIM)
  add_custom_command(OUTPUT ${man}/magrigd.json.5
    COMMAND ${CMAKE_COMMAND} -E make_directory ${man}
    COMMAND ${Python3_EXECUTABLE} ${gen} config ${PROJECT_SOURCE_DIR}/docs/configuration.md ${man}/magrigd.json.5
    DEPENDS ${gen} docs/configuration.md VERBATIM)
  add_custom_command(OUTPUT ${man}/magrigctl.bash
    COMMAND ${CMAKE_COMMAND} -E make_directory ${man}
    COMMAND ${Python3_EXECUTABLE} ${gen} completion $<TARGET_FILE:magrigctl> ${man}/magrigctl.bash
    DEPENDS magrigctl ${gen} VERBATIM)
  add_custom_target(magrig_man ALL DEPENDS ${man}/magrigctl.1 ${man}/magrigd.8 ${man}/magrigd.json.5
                                           ${man}/magrigctl.bash)
  install(FILES ${man}/magrigctl.1 DESTINATION ${CMAKE_INSTALL_MANDIR}/man1)
  install(FILES ${man}/magrigd.8 DESTINATION ${CMAKE_INSTALL_MANDIR}/man8)
  install(FILES ${man}/magrigd.json.5 DESTINATION ${CMAKE_INSTALL_MANDIR}/man5)
  install(FILES ${man}/magrigctl.bash DESTINATION ${CMAKE_INSTALL_DATADIR}/bash-completion/completions
          RENAME magrigctl)
  add_test(NAME Man.PagesAndCompletion
           COMMAND ${PROJECT_SOURCE_DIR}/tests/man_test.sh ${man} $<TARGET_FILE:magrigctl>)
else()
  message(STATUS "help2man or Python 3 not found: no man pages or completion")
endif()
if(MAGRIG_BENCH)
  find_package(benchmark REQUIRED)
  add_subdirectory(bench)
endif()

# The Python client, where Debian's python3 finds it (also under /usr/local).
install(DIRECTORY python/magrig DESTINATION lib/python3/dist-packages
        PATTERN "__pycache__" EXCLUDE)
include(cmake/Packaging.cmake)

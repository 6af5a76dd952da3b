cmake_minimum_required(VERSION 3.25)
project(magrig VERSION 0.1.0 LANGUAGES CXX)

# Layout (design card; dependencies point one way, no cycles):
#   calib/    pure calibration math (no I/O, no threads)     <- depends on nothing of ours
#   protocol/ JSON API messages                             <- calib
#   drivers/  turntable and magnetometer drivers            <- calib (types only)
#   config/   configuration loading and validation          <- calib, protocol
#   daemon/   magrigd                                       <- everything above
#   report/   the calibration report (HTML, SVG, three.js)  <- calib
#   cli/      magrigctl                                     <- calib, protocol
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
  add_compile_options(-Wno-maybe-uninitialized)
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
add_subdirectory(daemon)
add_subdirectory(cli)
add_subdirectory(sim)
add_subdirectory(tests)
if(MAGRIG_BENCH)
  find_package(benchmark REQUIRED)
  add_subdirectory(bench)
endif()

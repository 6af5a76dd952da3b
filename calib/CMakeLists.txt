add_library(magrig_calib
  attitude.cpp direct_fit.cpp calibration.cpp pose_checks.cpp cramer_rao.cpp compensation.cpp sample_csv.cpp pose_grouping.cpp pose_planning.cpp pose_planner.cpp pose_order.cpp schedule_forecast.cpp adaptive_design.cpp
  pose_statistics.cpp polar.cpp mount_presets.cpp)
target_include_directories(magrig_calib PUBLIC ${PROJECT_SOURCE_DIR})
# Boost.Math (headers only) for the outlier test's F quantiles.
find_package(Boost 1.74 REQUIRED)
target_link_libraries(magrig_calib PUBLIC Eigen3::Eigen PRIVATE Ceres::ceres Boost::headers)

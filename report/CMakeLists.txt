# The calibration report: HTML with SVG plots and a three.js view, from a job's JSON (pure).
add_library(magrig_report job_report.cpp svg_chart.cpp)
target_link_libraries(magrig_report PUBLIC magrig_calib nlohmann_json::nlohmann_json)

add_library(magrig_protocol json_reader.cpp fit_json.cpp plan_json.cpp calibration_formats.cpp api.cpp
            messages.cpp attitude_json.cpp)
target_link_libraries(magrig_protocol PUBLIC magrig_calib nlohmann_json::nlohmann_json)

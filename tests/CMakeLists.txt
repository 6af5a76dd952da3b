magrig_test(calib_tests
  SOURCES attitude_test.cpp direct_fit_test.cpp calibration_test.cpp cramer_rao_test.cpp
          compensation_test.cpp sample_csv_test.cpp seed_tables_test.cpp
  LIBS magrig_calib magrig_sim_physics)

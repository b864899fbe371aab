beliefdrive_add_module(io SOURCES csv.cc atomic_file.cc temp_dir.cc yaml.cc json.cc process.cc DEPS fmt::fmt yaml-cpp ${CMAKE_DL_LIBS})
beliefdrive_add_test(io_test SOURCES csv_test.cc yaml_test.cc json_test.cc process_test.cc DEPS beliefdrive_io)

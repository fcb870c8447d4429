# drivers: camera (Aravis), pose stream (UDP protocols), illumination/IO (libmodbus, SocketCAN).

# ABB EGM messages (egm.proto -> egm.pb.{h,cc}), generated code kept out of our warning list.
protobuf_generate_cpp(cfrp_egm_pb_sources cfrp_egm_pb_headers egm.proto)
add_library(cfrp_egm_proto STATIC ${cfrp_egm_pb_sources})
target_include_directories(cfrp_egm_proto SYSTEM PUBLIC ${PROJECT_BINARY_DIR})
target_link_libraries(cfrp_egm_proto PUBLIC protobuf::libprotobuf)

# Pose stream: wire protocols (also compiled into the fuzz targets) and the UDP source.
set(pose_protocol_sources protocols/pose_protocols.cc protocols/internal/xml_lite.cc)
set(pose_sources ${pose_protocol_sources} pose_source.cc pose_sequence.cc pose_udp.cc host_clock.cc)

# Camera (Aravis), illumination (libmodbus, CAN on a file descriptor), robot motion client.
set(io_sources camera.cc aravis_camera.cc thread_priority.cc illumination.cc illumination_modbus.cc
  illumination_can.cc robot_motion.cc modbus_server.cc)

cfrp_module(cfrp_drivers
  SOURCES ${pose_sources} ${io_sources}
  DEPS cfrp_geometry cfrp_egm_proto ZLIB::ZLIB)
target_link_libraries(cfrp_drivers PRIVATE PkgConfig::ARAVIS PkgConfig::MODBUS Threads::Threads)

# libFuzzer targets for the pose decoders (clang only): cmake -DCMAKE_CXX_COMPILER=clang++-14
# -DCFRP_FUZZ=ON, see docs/protocols.md.
option(CFRP_FUZZ "Build the libFuzzer targets (needs clang)" OFF)
if(CFRP_FUZZ)
  if(CMAKE_CXX_COMPILER_ID MATCHES "Clang")
    add_subdirectory(fuzz)
  else()
    message(WARNING "CFRP_FUZZ needs clang (CMAKE_CXX_COMPILER is ${CMAKE_CXX_COMPILER_ID}); "
                    "fuzz targets not built")
  endif()
endif()

cmake_minimum_required(VERSION 3.25)
project(cfrp_inspect VERSION 0.1.0 LANGUAGES C CXX)

# cfrp-inspect: inspection service for robot work-cells scanning CFRP parts.
# One library target per module folder; dependencies point downward only (docs/architecture.md).

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
set(CMAKE_RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)

include(cmake/warnings.cmake)

find_package(Eigen3 3.4 REQUIRED NO_MODULE)
find_package(OpenCV 4 REQUIRED COMPONENTS core imgproc imgcodecs calib3d)
find_package(embree 3.13 REQUIRED)
find_package(assimp REQUIRED)
find_package(tomlplusplus REQUIRED)
find_package(CLI11 CONFIG REQUIRED)
find_package(nlohmann_json 3 REQUIRED)
find_package(Threads REQUIRED)
find_package(ZLIB REQUIRED)
find_package(SQLite3 REQUIRED)
find_package(Protobuf REQUIRED)
find_package(CycloneDDS REQUIRED)
find_package(spdlog REQUIRED)
find_package(PkgConfig REQUIRED)
pkg_check_modules(ARAVIS REQUIRED IMPORTED_TARGET aravis-0.8)
pkg_check_modules(MODBUS REQUIRED IMPORTED_TARGET libmodbus)
pkg_check_modules(SYSTEMD REQUIRED IMPORTED_TARGET libsystemd)

# Third-party include directories are SYSTEM so their warnings do not reach our -Werror list.
add_library(cfrp_thirdparty INTERFACE)
target_include_directories(cfrp_thirdparty SYSTEM INTERFACE ${OpenCV_INCLUDE_DIRS})
target_link_libraries(cfrp_thirdparty INTERFACE Eigen3::Eigen)

include(CTest)
if(BUILD_TESTING)
  find_package(GTest REQUIRED)
  include(GoogleTest)
endif()

# Where tests and benchmarks find the shared real data (meshes, hand-eye dataset) by default;
# the environment variable CFRP_DATA_DIR overrides it at run time.
set(CFRP_DEFAULT_DATA_DIR "${CMAKE_SOURCE_DIR}/../shared/data" CACHE PATH
    "Default directory of the shared real data")

add_subdirectory(geometry)
add_subdirectory(config)
add_subdirectory(mapping)
add_subdirectory(drivers)
add_subdirectory(sim)
add_subdirectory(thermo)
add_subdirectory(calib)
add_subdirectory(idl)
add_subdirectory(store)
add_subdirectory(daemon)
add_subdirectory(tools)
add_subdirectory(systemd)
add_subdirectory(bench)
if(BUILD_TESTING)
  add_subdirectory(tests)
endif()

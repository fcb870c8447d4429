add_subdirectory(geometry)
add_subdirectory(config)
add_subdirectory(sim)
add_subdirectory(mapping)

# idl: DDS types. Cyclone's idlc generates C code (cfrp.h/cfrp.c); it is compiled once into the
# static library cfrp_idl that the daemon and `cfrp-inspect view` link.
idlc_generate(TARGET cfrp_idl_generated FILES cfrp.idl DEFAULT_EXTENSIBILITY final)
add_library(cfrp_idl STATIC)
target_link_libraries(cfrp_idl PRIVATE cfrp_idl_generated PUBLIC CycloneDDS::ddsc)
target_include_directories(cfrp_idl SYSTEM PUBLIC ${CMAKE_CURRENT_BINARY_DIR})

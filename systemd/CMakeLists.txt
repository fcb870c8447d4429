# systemd: the unit (configured with the install paths), the default config, and the unit
# configured against the build tree for `systemd-analyze verify` in the tests.
include(GNUInstallDirs)
set(CFRP_BINDIR ${CMAKE_INSTALL_FULL_BINDIR})
set(CFRP_SYSCONFDIR ${CMAKE_INSTALL_FULL_SYSCONFDIR})
set(CFRP_DOCDIR ${CMAKE_INSTALL_FULL_DOCDIR})
configure_file(cfrp-inspectd.service.in ${CMAKE_CURRENT_BINARY_DIR}/install/cfrp-inspectd.service @ONLY)
# For tests: the same unit pointing at the build's binaries.
set(CFRP_BINDIR ${CMAKE_BINARY_DIR}/bin)
set(CFRP_SYSCONFDIR ${CMAKE_CURRENT_BINARY_DIR}/etc)
configure_file(cfrp-inspectd.service.in ${CMAKE_CURRENT_BINARY_DIR}/build-tree/cfrp-inspectd.service @ONLY)

install(TARGETS cfrp-inspectd cfrp-inspect RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
install(FILES ${CMAKE_CURRENT_BINARY_DIR}/install/cfrp-inspectd.service
        DESTINATION lib/systemd/system)
install(FILES cfrp-inspect.toml DESTINATION ${CMAKE_INSTALL_SYSCONFDIR}/cfrp-inspect)
install(FILES ${PROJECT_SOURCE_DIR}/docs/operations.md ${PROJECT_SOURCE_DIR}/docs/config.md
        DESTINATION ${CMAKE_INSTALL_DOCDIR} OPTIONAL)

# tests for config
cfrp_test(config_test SOURCES config_test.cc DEPS cfrp_config)

# tests for mapping

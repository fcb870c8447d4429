# tests for geometry

# daemon: synchronizer, pipeline stages, scan sessions, DDS, cfrp-inspectd.

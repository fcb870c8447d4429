# drivers: camera (Aravis), pose stream (UDP protocols), illumination/IO (libmodbus, SocketCAN).

# brdfd. daemon/health (stats counters, Modbus TCP) is its own library so it
# can be tested and fuzzed alone.
subdir('health')

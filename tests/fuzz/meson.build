# tests/fuzz: libFuzzer harnesses (issue 8)

# Builds the example external program with the system C++ compiler.
CXX      ?= g++
CXXFLAGS ?= -O2 -std=c++17 -Wall -Wextra
BUILD    ?= build

$(BUILD)/emps_serial: emps_serial.cpp
	mkdir -p $(BUILD)
	$(CXX) $(CXXFLAGS) -o $@ $<

clean:
	rm -rf $(BUILD)
.PHONY: clean

# Host build of the firmware core (a shared library for the Python binding and
# the vector runner) and the cross build for the STM32F4 Discovery.
CC ?= cc
WARN := -std=c99 -pedantic -Wall -Wextra -Wconversion -Wdouble-promotion -Wshadow -Werror
SRCS := src/coilfield.c src/allocation.c src/surface.c src/estimation.c src/control.c src/step.c src/supervisor.c src/configure.c
BUILD ?= build

.PHONY: host clean
host: $(BUILD)/libmagman_fw.so

$(BUILD)/libmagman_fw.so: $(SRCS) include/magman_fw.h
	@mkdir -p $(BUILD)
	$(CC) $(WARN) -O2 -fPIC -shared -Iinclude -o $@ $(SRCS) -lm

clean:
	rm -rf $(BUILD)

# Host build of the firmware core (a shared library for the Python binding and
# the vector runner) and the cross build for the STM32F4 Discovery.
CC ?= cc
WARN := -std=c99 -pedantic -Wall -Wextra -Wconversion -Wdouble-promotion -Wshadow -Werror
SRCS := src/coilfield.c src/allocation.c src/surface.c src/estimation.c src/control.c src/step.c src/supervisor.c src/configure.c
# The twin's plant (double precision, self-contained) and its camera noise (numpy's
# default_rng, src/random.c): in the host library only, not in the controller
# device's cross builds.
PLANT_SRCS := src/plant.c src/random.c
BUILD ?= build

.PHONY: host clean
host: $(BUILD)/libmagman_fw.so

$(BUILD)/libmagman_fw.so: $(SRCS) $(PLANT_SRCS) include/magman_fw.h include/magman_cfg.h \
		include/magman_plant.h include/magman_random.h include/magman_normal_tables.h
	@mkdir -p $(BUILD)
	$(CC) $(WARN) -O2 -fPIC -shared -Iinclude -o $@ $(SRCS) $(PLANT_SRCS) -lm

clean:
	rm -rf $(BUILD)

# ---- cross build for the STM32F4 Discovery (Cortex-M4F) -------------------------
CROSS ?= arm-none-eabi-
MCU := -mcpu=cortex-m4 -mthumb -mfpu=fpv4-sp-d16 -mfloat-abi=hard
CROSS_FLAGS := $(WARN) $(MCU) -O3 -ffp-contract=fast -funroll-loops -fno-math-errno -ffunction-sections -fdata-sections \
	-Iinclude -Itests -Itarget $(EXTRA)
CROSS_LD := -nostartfiles -Wl,--gc-sections -Ttarget/stm32f4.ld --specs=nano.specs \
	--specs=nosys.specs -lm
VECTORS ?= $(BUILD)/vectors.c

.PHONY: cross-vectors cross-pil
cross-vectors: $(BUILD)/vectors.elf
cross-pil: $(BUILD)/pil.elf

$(BUILD)/vectors.elf: $(SRCS) tests/runner.c $(VECTORS) target/main_vectors.c target/startup.c \
		target/semihost.c target/stm32f4.ld include/magman_fw.h include/magman_cfg.h
	@mkdir -p $(BUILD)
	$(CROSS)gcc $(CROSS_FLAGS) -o $@ $(SRCS) tests/runner.c $(VECTORS) target/main_vectors.c \
		target/startup.c target/semihost.c $(CROSS_LD)

$(BUILD)/pil.elf: $(SRCS) target/main_pil.c target/startup.c target/stm32f4.ld include/magman_fw.h include/magman_cfg.h
	@mkdir -p $(BUILD)
	$(CROSS)gcc $(CROSS_FLAGS) -o $@ $(SRCS) target/main_pil.c target/startup.c $(CROSS_LD)


# Two entry points on a fresh machine: `make demo` (the paper's experiment) and `make test`.
# Each creates or updates the virtual environment (real Jazzy rclpy and messages from PyPI)
# and installs the package into it first. `make test` also needs the Debian packages the
# tests build with (system-deps: run as root it apt-get installs the missing ones, otherwise
# it stops naming the `sudo apt-get install` to run), then runs every test tier: core,
# package, node, graph, firmware and realtime (pytest markers, assigned per test module in
# test/conftest.py), on TEST_JOBS pytest-xdist workers: a test that waits on the wall clock
# leaves the cores to the others. `make test-core` runs only the core tier (plain pytest,
# no ROS process, no C toolchain); `make lint` the code style.

PYTHON ?= python3
# pytest-xdist workers of `make test` (two cores: the real-time tests mostly wait).
TEST_JOBS ?= 3
VENV ?= .venv
BIN := $(abspath $(VENV))/bin
DEPS_STAMP := $(VENV)/.deps-installed
PKG_STAMP := $(VENV)/.package-installed
CLI_STAMP := $(VENV)/.cli-kit-installed
TF2_STAMP := $(VENV)/.tf2-msgs-installed
# The real ros2 CLI, launch and launch_testing (upstream Jazzy wheels, not on PyPI) for the
# CLI tests, beside the repository unless ROS2_CLI_KIT names it. A ROS install's own CLI is
# used when one is sourced; with neither, those tests report "not run" with the reason.
ROS2_CLI_KIT ?= $(wildcard ../shared/ros2-cli-kit)
SOURCES := $(shell find wmr_backstepping config launch urdf -type f \( -name '*.py' -o -name '*.yaml' -o -name '*.urdf' \)) \
	setup.py setup.cfg package.xml resource/wmr_backstepping

# Debian packages the tests need: make, gcc and libc6-dev for the firmware's native protocol
# test, gcc-avr, avr-libc, arduino-core-avr and arduino-mk for its AVR builds, cmake and g++
# to build tf2_msgs from its definition (a venv of PyPI wheels has none), libsimavr-dev to
# run the compiled firmware in an AVR simulator, chromium and chromium-driver for the web
# planner's tests in a real headless browser, iproute2 and iptables for the robot and the PC
# as two network namespaces (tc's tbf and iptables' statistic match shape their link).
TEST_DEBS := make gcc libc6-dev gcc-avr avr-libc arduino-core-avr arduino-mk cmake g++ libsimavr-dev \
	chromium chromium-driver iproute2 iptables
# The packages of $(1) that dpkg does not list as installed (expanded only by system-deps).
missing_debs = $(strip $(shell for p in $(1); do \
	dpkg-query -W -f='$${db:Status-Abbrev}' $$p 2>/dev/null | grep -q '^ii' || echo $$p; done))
# The recipe for the missing packages $(1): none, nothing to do; as root, apt-get them;
# otherwise stop with the one line naming the command to run.
apt_install = $(if $(1),$(if $(filter 0,$(shell id -u)),apt-get update -qq && \
	DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $(1),$(error \
	missing Debian packages $(1); run: sudo apt-get install --no-install-recommends $(1))),@:)

# ament_index lookups need the venv prefix (the wheels put share/ament_index there).
export AMENT_PREFIX_PATH := $(abspath $(VENV))
export PYTHONDONTWRITEBYTECODE := 1

.PHONY: venv cli-kit tf2-msgs system-deps demo compare sweep identify planner simulate test test-core lint bench \
	bench-link clean

venv: $(PKG_STAMP)

cli-kit: $(CLI_STAMP)

# tf2_msgs for /tf (enable_odom_tf): a ROS install has it; here it is built from its .msg
# (interfaces/tf2_msgs, wire-compatible: the type hash depends only on the definition).
tf2-msgs: $(TF2_STAMP)

$(TF2_STAMP): $(DEPS_STAMP) scripts/build_tf2_msgs.sh interfaces/tf2_msgs/msg/TFMessage.msg
	bash scripts/build_tf2_msgs.sh $(VENV)
	@touch $@

system-deps:
	$(call apt_install,$(call missing_debs,$(TEST_DEBS)))

$(DEPS_STAMP): requirements-standalone.txt requirements-dev.txt
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -r requirements-dev.txt
	@touch $@

$(PKG_STAMP): $(DEPS_STAMP) $(SOURCES)
	$(BIN)/python -m pip install --quiet --no-deps --no-build-isolation --force-reinstall .
	@touch $@

# install.sh also links the package's executables into lib/<package> for ros2 run/launch:
# re-run whenever the package is reinstalled.
$(CLI_STAMP): $(PKG_STAMP)
ifneq ($(ROS2_CLI_KIT),)
	bash $(ROS2_CLI_KIT)/install.sh $(VENV)
	@touch $@
else
	@echo 'ros2-cli-kit not found (set ROS2_CLI_KIT=DIR): the ros2 CLI tests will not run'
endif

demo: venv
	$(BIN)/demo $(if $(SCENARIO),--params $(SCENARIO)) $(if $(OUT),--out $(OUT))

compare: venv
	$(BIN)/compare $(if $(SCENARIO),--params $(SCENARIO)) --out $(or $(OUT),results/comparison)

# The robustness sweep: N seeded runs of paper_circle_realistic.yaml, models +-20 % off.
sweep: venv
	$(BIN)/compare --sweep $(or $(N),20) --out $(or $(OUT),results/sweep)

# The simulated robot in real time with the web planner: open the URL it prints.
planner: venv
	$(BIN)/wmr_launch planner

# Excite the simulated robot, record it and identify its model (the bring-up recipe).
# (The recorder never overwrites a bag: give another OUT for a second run.)
identify: venv
	$(BIN)/wmr_launch excite --record $(or $(OUT),results/excite)/bag
	$(BIN)/identify $(or $(OUT),results/excite)/bag \
		--out $(or $(OUT),results/excite)/identified_theta.yaml \
		--figure $(or $(OUT),results/excite)/identified_theta.png

simulate: venv
	$(BIN)/simulate $(or $(SCENARIO),paper_circle.yaml)

test: system-deps venv cli-kit tf2-msgs
	$(BIN)/pytest -q -p no:cacheprovider -n $(TEST_JOBS) --dist loadgroup --no-loadscope-reorder --durations=20

test-core: venv
	$(BIN)/pytest -q -p no:cacheprovider -m core -n 2 --dist loadgroup --no-loadscope-reorder

lint: venv
	$(BIN)/pytest -q -p no:cacheprovider test/test_flake8.py test/test_pep257.py

bench: venv
	$(BIN)/python benchmarks/bench_graph.py
	$(BIN)/python benchmarks/bench_identify.py
	$(BIN)/python benchmarks/bench_sweep.py

# The odom -> cmd_vel loop across two network namespaces per QoS and link (root: netns).
bench-link: system-deps venv
	$(BIN)/python benchmarks/bench_link.py

clean:
	rm -rf $(VENV) build install log *.egg-info

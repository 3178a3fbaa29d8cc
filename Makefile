# The two commands a newcomer types: `make demo` and `make test`. Both set up what they need
# (a virtual environment with the pinned ROS 2 wheels, the wheels' CMake paths fixed for this
# interpreter, a colcon build of both packages) and reuse it the second time.
#
# ROS_DISTRO picks the wheels: kilted (default, requirements.txt, .venv/, build/ install/ log/)
# or jazzy (requirements-jazzy.txt, .venv-jazzy/, build-jazzy/ install-jazzy/ log-jazzy/), so
# both can live side by side: `ROS_DISTRO=jazzy make test`.
#
# ROS_VENDOR_DIR names a directory holding the vendored sources of the real launch stack and
# the `ros2` command line (ros2-launch-cli-src.tar.gz) and of the trimmed control_msgs
# (control_msgs-*-trimmed-src.tar.gz): `make env ROS_VENDOR_DIR=../shared/vendor` extracts them
# into vendor-src/ (git-ignored) and colcon builds them with the project. Without it they are
# not built, and the launch, CLI and FollowJointTrajectory tests skip saying so.
# ROS_VENDOR_SOURCES picks which of the two (default both): `ROS_VENDOR_SOURCES=control_msgs`
# builds control_msgs alone (.ci/run's Jazzy pass, whose tests need no launch stack). With ROS 2
# from apt sourced, launch, launch_testing and ros2cli come from the installation and the
# variable is ignored.
SHELL := /bin/bash
.SHELLFLAGS := -eo pipefail -c
PYTHON ?= python3
ROS_DISTRO ?= kilted
ifeq ($(ROS_DISTRO),kilted)
SUFFIX :=
else ifeq ($(ROS_DISTRO),jazzy)
SUFFIX := -jazzy
else
$(error ROS_DISTRO=$(ROS_DISTRO): the wheels of kilted and jazzy are pinned here; with another \
	distribution from apt, build with colcon as the README's "On a robot" section says)
endif
export ROS_DISTRO
VENV := .venv$(SUFFIX)
REQUIREMENTS := requirements$(SUFFIX).txt
BUILD := build$(SUFFIX)
INSTALL := install$(SUFFIX)
COLCON_LOG := log$(SUFFIX)
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
export PYTHONUNBUFFERED := 1
# Interface and package sources whose change needs a rebuild (Python sources do not: the build
# is a symlink install).
BUILD_INPUTS := $(wildcard motion_model_interfaces/msg/*.msg motion_model_interfaces/srv/*.srv \
	motion_model_interfaces/action/*.action) motion_model_interfaces/CMakeLists.txt \
	motion_model_interfaces/package.xml motion_model/package.xml motion_model/setup.py \
	motion_model/setup.cfg $(wildcard motion_model/launch/*.py motion_model/config/*.yaml \
	motion_model/config/robots/*.yaml)

# The vendored sources: each tarball is extracted once into vendor-src/, stamped by its name;
# colcon builds the folders of the tarballs picked (both distributions share the sources).
VENDOR_SRC := vendor-src
ROS_VENDOR_SOURCES ?= ros2-launch-cli control_msgs
VENDOR_PATTERN.ros2-launch-cli := ros2-launch-cli-src.tar.gz
VENDOR_PATTERN.control_msgs := control_msgs-*-trimmed-src.tar.gz
$(foreach source,$(ROS_VENDOR_SOURCES),$(if $(VENDOR_PATTERN.$(source)),,$(error \
	ROS_VENDOR_SOURCES=$(ROS_VENDOR_SOURCES): $(source) is not one of ros2-launch-cli, control_msgs)))
APT_ROS := $(filter /opt/ros/%,$(subst :, ,$(AMENT_PREFIX_PATH)))
ifneq ($(ROS_VENDOR_DIR),)
ifneq ($(APT_ROS),)
$(info ROS 2 from $(firstword $(APT_ROS)) is sourced: launch and ros2cli come from it; \
	ROS_VENDOR_DIR ignored)
else
VENDOR_TARBALLS := $(wildcard $(foreach source,$(ROS_VENDOR_SOURCES),\
	$(ROS_VENDOR_DIR)/$(VENDOR_PATTERN.$(source))))
ifeq ($(VENDOR_TARBALLS),)
$(error ROS_VENDOR_DIR=$(ROS_VENDOR_DIR) holds none of \
	$(foreach source,$(ROS_VENDOR_SOURCES),$(VENDOR_PATTERN.$(source))))
endif
endif
endif
VENDOR_STAMPS := $(addprefix $(VENDOR_SRC)/.,$(notdir $(VENDOR_TARBALLS)))
VENDOR_FOLDERS := $(addprefix $(VENDOR_SRC)/,$(sort $(foreach tarball,$(VENDOR_TARBALLS),\
	$(shell tar -tzf $(tarball) | sed -n 's|/.*||p' | sort -u))))
RUN := . scripts/env.sh &&

.PHONY: env demo soak test bench docs lint clean
env: $(INSTALL)/.built

# uv installs the pinned set (about 1.6 GB of wheels) in 10-20 s where pip takes two minutes.
# It copies from its cache instead of hard-linking: fix_wheel_paths.py rewrites files in
# place. --native-tls: the system's certificates, as pip uses them (a proxy's CA included).
# --compile-bytecode: uv writes no .pyc, and where PYTHONDONTWRITEBYTECODE is set (as on these
# machines) Python never does, so every process compiled matplotlib, scipy and rclpy again:
# 2.2 s to import the trajectory_server where 0.9 s do with the bytecode.
UV_VERSION := 0.13.8
UV_INSTALL = $(VENV)/bin/uv pip install --quiet --native-tls --link-mode copy --compile-bytecode \
	--python $(VENV)/bin/python
$(VENV)/.installed: $(REQUIREMENTS) scripts/fix_wheel_paths.py
	@test -x $(VENV)/bin/python || $(PYTHON) -m venv $(VENV)
	$(VENV)/bin/pip install --quiet uv==$(UV_VERSION)
	$(UV_INSTALL) -r $(REQUIREMENTS)
	$(VENV)/bin/python scripts/fix_wheel_paths.py
	@touch $@

# A tarball newer than its stamp replaces what was extracted from it.
$(VENDOR_SRC)/.%: $(ROS_VENDOR_DIR)/%
	@mkdir -p $(VENDOR_SRC)
	tar -tzf $< | sed -n 's|/.*||p' | sort -u | sed 's|^|$(VENDOR_SRC)/|' | xargs rm -rf
	tar -xzf $< -C $(VENDOR_SRC)
	@touch $@

# The project's two packages, and with ROS_VENDOR_DIR the vendored ones picked.
BASE_PATHS := motion_model motion_model_interfaces $(VENDOR_FOLDERS)
COLCON_BUILD = . $(VENV)/bin/activate && AMENT_PREFIX_PATH=$$VIRTUAL_ENV \
	CMAKE_PREFIX_PATH=$$VIRTUAL_ENV colcon --log-base $(COLCON_LOG) build --build-base $(BUILD) \
	--install-base $(INSTALL) --base-paths $(BASE_PATHS) --symlink-install \
	--event-handlers console_cohesion-
# The bytecode of what colcon built and of the project's sources, for the same reason (Python
# checks it against each source's time stamp, so an edited file is never run stale).
COMPILE_BYTECODE = $(VENV)/bin/python -m compileall -q -j 0
# That bytecode is also left in the build folders' own directories (not the sources they link
# to), where a package's data files are globbed: launch_testing's example_processes/* then
# takes its __pycache__ for a file and the next build fails. It goes before each build.
DROP_BUILD_BYTECODE = test ! -d $(BUILD) || find $(BUILD) -name __pycache__ -type d -prune \
	-exec rm -rf {} +
# The vendored packages build once per tarball (about 2-7 min on 2 cores); an edit of the
# project's own files then rebuilds only the project's two packages (seconds).
VENDOR_BUILT := $(if $(VENDOR_TARBALLS),$(INSTALL)/.vendor-built)
$(INSTALL)/.vendor-built: $(VENV)/.installed $(VENDOR_STAMPS)
	$(DROP_BUILD_BYTECODE)
	$(COLCON_BUILD) --packages-skip motion_model motion_model_interfaces \
		--cmake-args -DBUILD_TESTING=OFF
	$(COMPILE_BYTECODE) $(BUILD) $(INSTALL)
	@touch $@

$(INSTALL)/.built: $(VENV)/.installed $(BUILD_INPUTS) $(VENDOR_BUILT)
	$(DROP_BUILD_BYTECODE)
	$(COLCON_BUILD) --packages-select motion_model motion_model_interfaces \
		--cmake-args -DBUILD_TESTING=OFF
	$(COMPILE_BYTECODE) $(BUILD)/motion_model $(BUILD)/motion_model_interfaces \
		$(INSTALL)/motion_model $(INSTALL)/motion_model_interfaces
	@touch $@

demo: env
	$(RUN) motion-model demo --bag data/juggling_demonstrations --out out

# The loop for SOAK_MINUTES with faults injected at random (seeded) times; a table and
# out/soak/soak_report.json; exits non-zero when a target is missed. Not part of `make test`
# (its 2-minute version is: motion_model/test/demo/test_soak.py). SOAK_RECORD=FILE also writes
# the record the README quotes (docs/results/soak.json).
SOAK_MINUTES ?= 30
SOAK_SEED ?= 0
SOAK_RECORD ?=
soak: env
	$(RUN) motion-model soak --minutes $(SOAK_MINUTES) --seed $(SOAK_SEED) \
		--bag data/juggling_demonstrations --out out/soak $(if $(SOAK_RECORD),--record $(SOAK_RECORD))

# TESTS: the test paths to run (default: all of them).
TESTS ?= motion_model/test
test: env
	$(RUN) pytest $(TESTS)

bench: env $(VENV)/.bench-installed
	$(RUN) $(VENV)/bin/python bench/run_all.py

# The peers the LASA benchmark compares against (bench-only: not in requirements.txt).
$(VENV)/.bench-installed: bench/requirements.txt $(VENV)/.installed
	$(UV_INSTALL) -r bench/requirements.txt
	@touch $@

# The reference pages generated from the code (docs/nodes/, docs/task-file.md); test_docs.py
# fails when they are out of date.
docs: env
	$(RUN) $(VENV)/bin/python scripts/make_docs.py

clean:
	rm -rf $(BUILD) $(INSTALL) $(COLCON_LOG)

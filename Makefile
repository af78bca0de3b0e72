# One-command entry points; each creates the virtualenv (.venv) on first use.
#   make demo   simulate -> bags -> train STAR and ARHMM -> evaluate -> live estimator -> report/
#   make test   the test suite (real processes over real DDS on loopback)
#   make bench  benchmarks (figures printed, nothing asserted)
#   make colcon build both packages with colcon into build/ and install/ (ROS layout)
#   make venv   only the set-up: .venv with everything from PyPI, star_ros_interfaces built into it
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.star_ros-installed

# The message package is ament_cmake + rosidl: pip cannot generate its type support, so it is
# configured, built and installed into the venv with the cmake/ninja/ament/rosidl wheels of the
# `ros` extra (the venv is the install prefix: the messages import with no environment set up).
IFACE       := interfaces/star_ros_interfaces
IFACE_BUILD := $(VENV)/.build/star_ros_interfaces
IFACE_STAMP := $(VENV)/.star_ros_interfaces-installed
VENV_ABS     = $(abspath $(VENV))

.PHONY: venv interfaces test demo bench colcon clean

venv: $(STAMP) $(IFACE_STAMP)
interfaces: $(IFACE_STAMP)

$(STAMP): setup.py package.xml
	@$(PYTHON) -c 'import sys; assert sys.version_info[:2] <= (3, 11), "pybullet has wheels only up to Python 3.11; set PYTHON=python3.11"'
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[ros,report,test,robots]'
	touch $@

# Rebuilt when a message, the package files or the venv's wheels change.  The wheels' exports
# name their build host's Python/NumPy headers; the fix points them at this venv's (idempotent).
$(IFACE_STAMP): $(STAMP) $(wildcard $(IFACE)/msg/*.msg) $(IFACE)/CMakeLists.txt \
                $(IFACE)/package.xml interfaces/fix_wheel_cmake_exports.py
	$(PY) interfaces/fix_wheel_cmake_exports.py $(VENV)
	PATH="$(VENV_ABS)/bin:$$PATH" $(VENV)/bin/cmake -G Ninja -S $(IFACE) -B $(IFACE_BUILD) \
	  -DCMAKE_INSTALL_PREFIX="$(VENV_ABS)" -DCMAKE_PREFIX_PATH="$(VENV_ABS)" \
	  -DPython3_EXECUTABLE="$(VENV_ABS)/bin/python" -DBUILD_TESTING=OFF --log-level=WARNING
	PATH="$(VENV_ABS)/bin:$$PATH" $(VENV)/bin/cmake --build $(IFACE_BUILD)
	$(VENV)/bin/cmake --install $(IFACE_BUILD) > $(IFACE_BUILD)/install.log
	cd / && $(VENV_ABS)/bin/python -c 'import star_ros_interfaces.msg as m; m.PhaseEstimate; m.StatePrediction'
	touch $@

test: venv
	$(PY) -m pytest test

demo: venv
	$(PY) -m star_ros.demo --out report --force

bench: venv
	for b in bench/bench_*.py; do echo "== $$b"; $(PY) $$b || exit 1; done

# colcon_defaults.yaml adds the nested interfaces/ to the base paths; the venv is the underlay.
colcon: venv
	PATH="$(VENV_ABS)/bin:$$PATH" AMENT_PREFIX_PATH="$(VENV_ABS)" CMAKE_PREFIX_PATH="$(VENV_ABS)" \
	  $(VENV)/bin/colcon build --build-base build --install-base install \
	  --cmake-args -DPython3_EXECUTABLE="$(VENV_ABS)/bin/python" -DBUILD_TESTING=OFF

clean:
	rm -rf build install log .pytest_cache

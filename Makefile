# One-command entry points; each creates the virtualenv (.venv) on first use.
#   make demo   simulate -> bags -> train STAR and ARHMM -> evaluate -> live estimator -> report/
#   make test   the test suite (real processes over real DDS on loopback)
#   make bench  benchmarks (figures printed, nothing asserted)
#   make colcon build the package with colcon into build/ and install/ (ROS layout)
#   make venv   only the set-up: .venv with everything from PyPI, the messages built into it
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.star_ros-installed

# The package is ament_cmake + rosidl (CMakeLists.txt): pip cannot generate the messages' type
# support, so the messages alone (STAR_ROS_INSTALL_PYTHON=OFF: pip -e provides the code) are
# configured, built and installed into the venv with the cmake/ninja/ament/rosidl wheels of the
# `ros` extra (the venv is the install prefix: star_ros.msg imports with no environment set up).
MSG_BUILD := $(VENV)/.build/star_ros
MSG_STAMP := $(VENV)/.star_ros_msgs-installed
VENV_ABS   = $(abspath $(VENV))

.PHONY: venv msgs test demo bench colcon clean

venv: $(STAMP) $(MSG_STAMP)
msgs: $(MSG_STAMP)

$(STAMP): setup.py package.xml
	@$(PYTHON) -c 'import sys; assert sys.version_info[:2] <= (3, 11), "pybullet has wheels only up to Python 3.11; set PYTHON=python3.11"'
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[ros,report,test,robots]'
	touch $@

# Rebuilt when a message, the package files or the venv's wheels change.  The wheels' exports
# name their build host's Python/NumPy headers; the fix points them at this venv's (idempotent).
$(MSG_STAMP): $(STAMP) $(wildcard msg/*.msg) CMakeLists.txt package.xml star_ros/__init__.py \
              scripts/fix_wheel_cmake_exports.py
	$(PY) scripts/fix_wheel_cmake_exports.py $(VENV)
	PATH="$(VENV_ABS)/bin:$$PATH" $(VENV)/bin/cmake -G Ninja -S . -B $(MSG_BUILD) \
	  -DSTAR_ROS_INSTALL_PYTHON=OFF -DCMAKE_INSTALL_PREFIX="$(VENV_ABS)" \
	  -DCMAKE_PREFIX_PATH="$(VENV_ABS)" -DPython3_EXECUTABLE="$(VENV_ABS)/bin/python" \
	  -DBUILD_TESTING=OFF --log-level=WARNING
	PATH="$(VENV_ABS)/bin:$$PATH" $(VENV)/bin/cmake --build $(MSG_BUILD)
	$(VENV)/bin/cmake --install $(MSG_BUILD) > $(MSG_BUILD)/install.log
	cd / && $(VENV_ABS)/bin/python -c 'import star_ros.msg as m, star_ros.nodes; m.PhaseEstimate; m.StatePrediction'
	touch $@

test: venv
	$(PY) -m pytest test

demo: venv
	$(PY) -m star_ros.demo --out report --force

bench: venv
	for b in bench/bench_*.py; do echo "== $$b"; $(PY) $$b || exit 1; done

# plain colcon in the repository root (one package); the venv is the underlay.
colcon: venv
	PATH="$(VENV_ABS)/bin:$$PATH" AMENT_PREFIX_PATH="$(VENV_ABS)" CMAKE_PREFIX_PATH="$(VENV_ABS)" \
	  $(VENV)/bin/colcon build --build-base build --install-base install \
	  --cmake-args -DPython3_EXECUTABLE="$(VENV_ABS)/bin/python" -DBUILD_TESTING=OFF

clean:
	rm -rf build install log .pytest_cache

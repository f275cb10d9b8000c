# Two commands do all the set-up on a fresh machine: `make trial` and `make test`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
SCENARIO ?= lab_2drone
# Each `make trial` gets its own run folder (a finished run's folder is never overwritten);
# runs/trials/latest points at the newest.
OUT ?= runs/trials/$(shell date -u +%Y%m%d-%H%M%S)
# Ray is needed by the sweep tests; it comes from the registry like everything else.
EXTRAS ?= test,ray

.PHONY: venv test lint format trial bench clean ros

# ROS 1 for `testbed serve` and `testbed trial --plant ros` (and their tests): Debian's
# packages for the system Python, installed only where missing and only where apt exists
# (a lab with Noetic in /opt/ros already has them; ROS_PYTHONPATH points the venv elsewhere).
ROS_DEBS := ros-core python3-rospy python3-rosbag python3-rostopic python3-geometry-msgs \
	python3-std-msgs python3-nav-msgs python3-sensor-msgs python3-tf2-msgs \
	python3-visualization-msgs python3-rosgraph-msgs
ROS_PY := $${ROS_PYTHONPATH:-/opt/ros/noetic/lib/python3/dist-packages}
ROS_CHECK := import rospy, genpy, rosbag, rostopic, geometry_msgs.msg, std_msgs.msg, nav_msgs.msg, \
	sensor_msgs.msg, tf2_msgs.msg, rosgraph_msgs.msg
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)
HAVE_APT := $(shell command -v apt-get)

venv: $(STAMP)

# Reinstall only when the project's metadata changes.
$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[$(EXTRAS)]'
	touch $(STAMP)

# The checks that hold the design: style, formatting, the dependency rule between the five
# packages (contracts in pyproject.toml) and the types (mypy with the pydantic plugin).
lint: venv
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/lint-imports
	$(BIN)/mypy

format: venv
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

test: lint $(if $(HAVE_APT),ros)
	$(BIN)/python -m pytest -q

ros:
	@if command -v roscore >/dev/null && PYTHONPATH=$(ROS_PY) /usr/bin/python3 -c "$(ROS_CHECK)" 2>/dev/null; then \
		echo "ROS 1: roscore and rospy present"; \
	elif command -v apt-get >/dev/null; then \
		$(SUDO) apt-get update -q && \
		DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -q --no-install-recommends $(ROS_DEBS); \
	else \
		echo "make ros: no apt-get here; install ROS 1 (e.g. Noetic in /opt/ros/noetic) and set ROS_PYTHONPATH to its dist-packages" >&2; \
		exit 1; \
	fi

trial: venv
	$(BIN)/testbed trial $(SCENARIO) --out $(OUT); rc=$$?; \
		ln -sfn $(abspath $(OUT)) runs/trials/latest 2>/dev/null || true; exit $$rc

bench: venv
	$(BIN)/testbed bench all --out runs/bench

clean:
	rm -rf $(VENV) runs .pytest_cache .ruff_cache .mypy_cache .import_linter_cache

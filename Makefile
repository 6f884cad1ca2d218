# Two commands do everything: `make demo` and `make test`. Both set up .venv first.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: setup test lint unit sim integration bench demo clean paper

setup: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev,sim,ground,bench,mocap]'
	touch $(STAMP)

lint: setup
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/mypy

test: lint
	$(VENV)/bin/pytest -q -n 2 --dist loadgroup --durations=25

unit: setup
	$(VENV)/bin/pytest -q -m unit

sim: setup
	$(VENV)/bin/pytest -q -m sim

integration: setup
	$(VENV)/bin/pytest -q -m integration

bench: setup
	$(PY) -m benchmarks.planner
	$(PY) -m benchmarks.controller

# make demo MOCAP_FORMAT=rmw_zenoh: mocap as a ROS 2 driver on rmw_zenoh sends it (no bridge),
# the service's odometry out the same way; report in reports/demo-rmw_zenoh
# make demo MOCAP_FORMAT=natnet: the simulator streams as OptiTrack Motive, companion mocap
# forwards it onto Zenoh; report in reports/demo-natnet
# make demo PX4_LINK=zenoh COMMAND_PATH=actuators (or rates, motors): through the simulated PX4
# 1.18's own Zenoh bridge ([px4] link = "zenoh"); report in reports/demo-zenoh-actuators
demo: setup
	$(PY) -m sim.demo --out reports/demo$(if $(MOCAP_FORMAT),-$(MOCAP_FORMAT))$(if $(PX4_LINK),-$(PX4_LINK))$(if $(COMMAND_PATH),-$(COMMAND_PATH))$(if $(MOCAP_FORMAT), --mocap-format $(MOCAP_FORMAT))$(if $(PX4_LINK), --px4-link $(PX4_LINK))$(if $(COMMAND_PATH), --path $(COMMAND_PATH))

paper: setup
	$(PY) -m benchmarks.paper --out reports/paper

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .mypy_cache .ruff_cache

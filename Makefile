# The two commands a newcomer needs: `make demo` (the main job) and `make test`.
# Both create .venv on first use from requirements.txt (the one place versions are pinned);
# `make test` adds the optional Ray backend (requirements-ray.txt), `make demo` stays without.
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
RAY     := $(VENV)/.installed-ray
PYTHON  ?= python3

# DDS stays on this machine and on a domain of its own (see README, "Network").
export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST
export ROS_DOMAIN_ID ?= 42

.PHONY: setup demo test test-all bench clean

setup: $(STAMP)

$(STAMP): requirements.txt setup.py setup.cfg package.xml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --disable-pip-version-check -r requirements.txt
	$(BIN)/pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation -e .
	touch $(STAMP)

# The main job: the ROS 2 system (mentor_sim, observer_agent, em_learner, recorder) over DDS on
# this machine, running the paper's protocol (T = 5000, sync mode), leaving a bag in bags/.
demo: $(STAMP)
	$(BIN)/imitation-ros launch --mode sync --t-max 5000 --model factored

$(RAY): $(STAMP) requirements-ray.txt
	$(BIN)/pip install --quiet --disable-pip-version-check -r requirements-ray.txt
	touch $(RAY)

test: $(RAY)
	$(BIN)/python -m pytest -q --durations=20

bench: $(STAMP)
	$(BIN)/python -m benchmarks

clean:
	rm -rf $(VENV) build install log results/demo

# The two commands of the README. Both set the machine up first (idempotent).
.PHONY: demo test test-all bench mutate setup

export MUJOCO_GL ?= egl
VENV := .venv/bin

setup:
	@bash scripts/setup.sh

## Run the main job end to end on the bundled defaults.
demo: setup
	$(VENV)/twin capture --rgbd fixtures/ --out runs/demo/capture
	$(VENV)/control pick --driver mock --scene runs/demo/capture/target_obstacles/scene.json --out runs/demo/pick

## Lint and run the fast test suite (what CI runs).
test: setup
	$(VENV)/ruff check .
	$(VENV)/pytest

## Everything, slow tests included.
test-all: setup
	$(VENV)/ruff check .
	$(VENV)/pytest -m ""

## Mutation testing of the safety-critical modules ([tool.mutmut] in pyproject.toml).
mutate: setup
	$(VENV)/pip install -q mutmut==3.8.1
	$(VENV)/mutmut run; $(VENV)/python scripts/mutation_report.py

## Benchmarks: print tables, write JSON under bench/results/, regenerate docs/benchmarks.md.
bench: setup
	$(VENV)/python bench/render.py
	$(VENV)/python bench/bus.py
	$(VENV)/python bench/perception.py
	$(VENV)/python bench/cell.py
	$(VENV)/python bench/twins.py
	$(VENV)/python bench/sim.py
	$(VENV)/python bench/servo.py --policy learned
	$(VENV)/python bench/servo.py --policy learned --paced
	$(VENV)/python bench/servo.py --policy oracle
	$(VENV)/python bench/servo.py --preset paper
	$(VENV)/python bench/qp.py
	$(VENV)/python bench/networks.py
	$(VENV)/pip install -q -e '.[runtimes]' && $(VENV)/python bench/runtimes.py
	$(VENV)/python bench/evaluate.py
	$(VENV)/python bench/pick.py
	$(VENV)/python bench/soak.py --picks 50
	$(VENV)/python bench/report.py

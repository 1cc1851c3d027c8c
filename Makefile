# nanopos — the two commands a fresh machine needs are `make demo` and `make test`.
SHELL := /bin/bash
.DEFAULT_GOAL := help
VENV := .venv
ENV := source env.sh &&
KERNEL_SOURCES := $(shell find src -path '*/nanopos_*/models/*.py' -o -path '*/nanopos_*/laws/*.py' \
                    -o -path '*/nanopos_control/analysis/*.py' -o -path '*/nanopos_control/tuning/*.py' \
                    -o -path '*/nanopos_control/export/*.py' | sort) \
                  $(addprefix src/nanopos_plant/nanopos_plant/,guarded_stage.py safe_output.py stuck_sensor.py \
                    stage_events.py stage_parameters.py lockstep_protocol.py frame_checks.py parameter_spec.py \
                    trajectory_parameters.py nodes/stage_specs.py) \
                  $(addprefix src/nanopos_control/nanopos_control/,law_binding.py law_ports.py) \
                  src/nanopos_ident/nanopos_ident/frame_identifier.py

.PHONY: help setup build demo test lint pytest bench soak clean

help:  ## list the targets
	@grep -E '^[a-z-]+:.*## ' $(MAKEFILE_LIST) | sed 's/:.*## /\t/'

setup:  ## venv with pinned wheels, CMake fix, colcon build (idempotent, seconds when nothing changed)
	@bash scripts/setup.sh

build: setup  ## same as setup

demo: setup  ## run the main job: DI control of the Table 3.1 stage, recorded and analysed
	@$(ENV) nanopos demo

test: setup lint pytest  ## the whole suite: lint, kernel tests, node tests over DDS

lint: setup  ## ruff on everything, mypy on the kernels
	@$(ENV) ruff check src test bench conftest.py
	@$(ENV) mypy $(KERNEL_SOURCES)

pytest: setup
	@$(ENV) bash scripts/run_tests.sh $(PYTEST_ARGS)

bench: setup  ## every benchmark in bench/ but the soak, each printing ratios measured side by side
	@$(ENV) for b in bench/*.py; do [ "$$b" = bench/soak.py ] && continue; echo "== $$b"; python $$b || exit 1; done

soak: setup  ## the 10-minute distributed soak with the recorder and live parameter changes
	@$(ENV) python bench/soak.py --minutes 10

clean:  ## remove build products (keeps the venv)
	rm -rf build install log

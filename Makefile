# Phasecat — run `make help` for the targets.
SHELL := /bin/bash
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
PYTEST_ARGS ?=

.DEFAULT_GOAL := help

.PHONY: help venv demo screenshot test test-fast bench lint schemas clean up down check-deploy chaos

help: ## list the targets
	@grep -E '^[a-zA-Z_-]+:.*?## ' $(MAKEFILE_LIST) | awk 'BEGIN {FS = ":.*?## "}; {printf "  make %-10s %s\n", $$1, $$2}'

# pip's and setuptools' build chatter (a few hundred lines) goes to $(VENV)/install.log; a failure shows its end.
$(STAMP): pyproject.toml
	@echo "creating $(VENV) and installing phasecat[all,test] (a few minutes; log: $(VENV)/install.log)"
	@$(PYTHON) -m venv $(VENV)
	@$(VENV)/bin/pip install --quiet --upgrade pip > $(VENV)/install.log 2>&1 || { tail -n 40 $(VENV)/install.log; exit 1; }
	@$(VENV)/bin/pip install --quiet -e '.[all,test]' >> $(VENV)/install.log 2>&1 || { tail -n 40 $(VENV)/install.log; exit 1; }
	@touch $(STAMP)
	@echo "$(VENV) ready"

venv: $(STAMP) ## create .venv and install Phasecat with its test extras

demo: $(STAMP) ## run a whole synthetic campaign in embedded mode (no servers) into demo-output/
	$(PY) -m phasecat.services.demo --out demo-output

# the plots of one medium's channel in the campaign report that `make demo` wrote, for docs/campaigns.md
REPORT_PLOTS ?= \#plots-milk-diluted-G
screenshot: $(STAMP) ## docs/campaign-report.png from demo-output/campaign-report/ (run `make demo` first)
	$(PY) -m phasecat.testing.screenshot demo-output/campaign-report/index.html docs/campaign-report.png \
		--selector '$(REPORT_PLOTS)'

test: $(STAMP) ## run every test: tests/unit, tests/integration, tests/system (starts its own servers)
	$(PY) -m pytest $(PYTEST_ARGS)

test-fast: $(STAMP) ## the unit tier only: tests/unit (no servers), without the tests marked slow
	$(PY) -m pytest tests/unit -m "not slow and not integration and not browser" $(PYTEST_ARGS)

bench: $(STAMP) ## measure run time against error; writes docs/benchmarks.md
	$(PY) -m bench --out docs/benchmarks.md

# mypy cannot follow setuptools' editable import hook; a link named like the package gives it the namespace.
lint: $(STAMP) ## ruff + mypy
	$(VENV)/bin/ruff check __init__.py schemas pipelines services testing tests bench
	@mkdir -p build/mypy-path && ln -sfn $(CURDIR) build/mypy-path/phasecat
	MYPYPATH=build/mypy-path $(VENV)/bin/mypy -p phasecat.schemas -p phasecat.pipelines -p phasecat.services -m phasecat

STACK ?= .stack

up: $(STAMP) ## start the compose topology as plain processes under $(STACK)/ (Redis, S3, PostgreSQL, catalogue, workers, agent)
	$(PY) deploy/stack.py up --state $(STACK)

down: ## stop what `make up` started
	$(PY) deploy/stack.py down --state $(STACK)

CHAOS_SCALE ?= $(if $(PHASECAT_CHAOS_SCALE),$(PHASECAT_CHAOS_SCALE),1)
CHAOS_SETS ?= $(if $(PHASECAT_CHAOS_SETS),$(PHASECAT_CHAOS_SETS),30)

chaos: $(STAMP) ## the fault rig on network namespaces (root): each fault during a campaign; writes chaos-report.json
	$(PY) -m phasecat.testing.chaos --scale $(CHAOS_SCALE) --sets $(CHAOS_SETS) --report chaos-report.json

check-deploy: ## validate docker-compose.yml (compose-go) and the Prometheus alert rules (promtool)
	cd deploy/compose-check && go run . ../../docker-compose.yml
	cd deploy && promtool check rules prometheus-alerts.yml && promtool test rules prometheus-alerts.test.yml

schemas: $(STAMP) ## export JSON Schemas to schemas/json/
	$(PY) -m schemas

clean: ## remove generated outputs (keeps .venv)
	rm -rf demo-output phasecat-data chaos-report.json .pytest_cache .mypy_cache .ruff_cache

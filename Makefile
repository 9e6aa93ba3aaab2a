# flexbridge developer tasks. Needs only Python >= 3.11 on the PATH; everything else is
# installed into .venv on first use.

PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
OUT    ?= out

# The package is installed in strict editable mode (a link tree that mypy can read),
# which sees edits to existing files but not new files: the install is redone whenever
# pyproject.toml or the set of package files changes.
PKG_LIST   := $(VENV)/.package-files
STAMP      := $(VENV)/.installed
# The development environment's pinned versions (make lock makes them again).
CONSTRAINTS := constraints.txt
DEV_EXTRAS  := dev,plot,bridges,dataset,master,slave

# LeRobot's own environment, the judge of the LeRobot integration (docs/lerobot.md): lerobot
# 0.4.4 with torch 2.14.1 and torchvision 0.29.1 (about 5.5 GB), flexbridge and its plugin.
LEROBOT_VENV  ?= .venv-lerobot
LR_BIN        := $(LEROBOT_VENV)/bin
LEROBOT_STAMP := $(LEROBOT_VENV)/.installed
LEROBOT_REQS  := integrations/lerobot/requirements.txt

.PHONY: help venv lock test test-unit lint format bench stress demo wheelhouse clean lerobot lerobot-venv

help:
	@echo "make demo    the end-to-end demo on this machine"
	@echo "make test    the test suite"
	@echo "make test-unit  the suite without the tests that start processes (under a minute)"
	@echo "make lint    ruff and mypy"
	@echo "make bench   benchmarks, printed as tables"
	@echo "make stress  the demo and an idle slave beside CPU hogs (long: see bench/stress.py)"
	@echo "make format  ruff format"
	@echo "make wheelhouse  one archive for an offline install (Pi and workstation), verified"
	@echo "make lock    pin the development environment again to the index's newest releases"
	@echo "make lerobot the LeRobot integration judged by LeRobot itself (its own venv, ~5.5 GB)"

$(BIN)/python:
	@$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else "flexbridge needs Python >= 3.11; set PYTHON=python3.11")'
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

venv: $(BIN)/python
	@find common master slave console bridges learning demos tools -type f \( -name '*.py' -o -name 'py.typed' \) | LC_ALL=C sort > $(PKG_LIST).new
	@if [ ! -f $(STAMP) ] || ! cmp -s $(PKG_LIST).new $(PKG_LIST) || [ pyproject.toml -nt $(STAMP) ] || [ $(CONSTRAINTS) -nt $(STAMP) ]; then \
		echo "installing flexbridge[$(DEV_EXTRAS)] into $(VENV), pinned by $(CONSTRAINTS) (the first time: a minute or two, about 500 MB)"; \
		start=$$(date +%s); \
		if $(BIN)/python -m pip install --quiet -c $(CONSTRAINTS) -e '.[$(DEV_EXTRAS)]' --config-settings editable_mode=strict > $(VENV)/install.log 2>&1; then \
			mv $(PKG_LIST).new $(PKG_LIST) && touch $(STAMP); \
			echo "installed in $$(( $$(date +%s) - start )) s; $(VENV) holds $$(du -sm $(VENV) | cut -f1) MB (pip's output: $(VENV)/install.log)"; \
		else cat $(VENV)/install.log; echo "the install failed (above; also in $(VENV)/install.log)"; exit 1; fi; \
	else rm -f $(PKG_LIST).new; fi

# A fresh venv from the index's newest releases within pyproject.toml's ranges; its versions
# become constraints.txt (the comment at its top is kept). Check with make lint test.
lock:
	@rm -rf $(VENV)-lock && $(PYTHON) -m venv $(VENV)-lock && $(VENV)-lock/bin/python -m pip install --quiet --upgrade pip
	$(VENV)-lock/bin/python -m pip install --quiet '.[$(DEV_EXTRAS)]'
	@{ grep '^#' $(CONSTRAINTS); $(VENV)-lock/bin/python -m pip freeze --exclude flexbridge; } > $(CONSTRAINTS).new
	@mv $(CONSTRAINTS).new $(CONSTRAINTS) && rm -rf $(VENV)-lock
	@echo "$(CONSTRAINTS): $$(grep -vc '^#' $(CONSTRAINTS)) pinned; now make lint test, then commit it"

test: venv
	$(BIN)/python -m pytest

test-unit: venv
	$(BIN)/python -m pytest -m "not process"

lint: venv
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy -p flexbridge.common -p flexbridge.master -p flexbridge.slave -p flexbridge.console -p flexbridge.bridges -p flexbridge.learning -p flexbridge.demos -p flexbridge.tools
	$(BIN)/mypy tests bench
	$(BIN)/lint-imports

format: venv
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

bench: venv
	$(BIN)/python -m bench

# STRESS_ARGS, e.g. "--demos 5 --hogs 6 --idle-minutes 0 --realtime 20"
STRESS_ARGS ?=
stress: venv
	$(BIN)/python -m bench.stress --out $(OUT)/stress $(STRESS_ARGS)

wheelhouse: venv
	$(BIN)/python deploy/wheelhouse.py

# --no-compile: torch's thousands of modules are compiled when first imported instead (the
# install takes half the time). The plugin is installed as a wheel, not in editable mode:
# LeRobot may not find an editable plugin (lerobot issue 2400).
$(LEROBOT_STAMP): $(LEROBOT_REQS) pyproject.toml integrations/lerobot/pyproject.toml
	@$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info[:2] == (3, 11) else "make lerobot needs Python 3.11 (lerobot 0.4.4); set PYTHON=python3.11")'
	@echo "installing lerobot 0.4.4, torch 2.14.1 and torchvision 0.29.1 into $(LEROBOT_VENV) (the first time: two to three minutes, about 5.5 GB)"
	@start=$$(date +%s); log=$(LEROBOT_VENV)/install.log; mkdir -p $(LEROBOT_VENV); rm -f $(LEROBOT_STAMP); \
	{ [ -x $(LR_BIN)/python ] || $(PYTHON) -m venv $(LEROBOT_VENV); } > $$log 2>&1 && \
	$(LR_BIN)/python -m pip install --no-compile torch==2.14.1 torchvision==0.29.1 >> $$log 2>&1 && \
	$(LR_BIN)/python -m pip install --no-compile --no-deps lerobot==0.4.4 >> $$log 2>&1 && \
	$(LR_BIN)/python -m pip install --no-compile -r $(LEROBOT_REQS) >> $$log 2>&1 && \
	$(LR_BIN)/python -m pip install --no-compile '.[slave,master,dataset]' >> $$log 2>&1 && \
	touch $(LEROBOT_STAMP) && \
	echo "installed in $$(( $$(date +%s) - start )) s; $(LEROBOT_VENV) holds $$(du -sm $(LEROBOT_VENV) | cut -f1) MB (pip's output: $$log)" || \
	{ grep -v '^WARNING: Location' $$log | tail -30; echo "the LeRobot install failed (above; all of it in $$log)"; exit 1; }

lerobot-venv: $(LEROBOT_STAMP)
	@$(LR_BIN)/python -m pip install --quiet --no-compile --no-deps --no-build-isolation --force-reinstall . integrations/lerobot > $(LEROBOT_VENV)/plugin.log 2>&1 || { cat $(LEROBOT_VENV)/plugin.log; exit 1; }

lerobot: lerobot-venv
	HF_HUB_OFFLINE=1 $(LR_BIN)/python -m pytest -p no:cacheprovider -rP tests/lerobot

demo: venv
	$(BIN)/flexbridge demo --out $(OUT)/demo

clean:
	rm -rf $(VENV) $(LEROBOT_VENV) build *.egg-info .pytest_cache .mypy_cache .ruff_cache $(OUT)

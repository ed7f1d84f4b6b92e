# wmrslip: `make` runs the main job, `make test` runs the tests. Both set up
# everything they need on a fresh machine first.
SHELL := /bin/bash
.DEFAULT_GOAL := all

PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
CLI    := $(VENV)/bin/wmrslip
STAMP  := $(VENV)/.setup-stamp
OUT    ?= out
# Debian packages the checks need: clang (second compiler, libFuzzer),
# valgrind (callgrind counts), gcc-arm-none-eabi (`make size`, `make pil`),
# libnewlib-arm-none-eabi (the target's libc/libm), qemu-system-arm (`make
# pil`: the emulated Cortex-M4F), cppcheck (its MISRA addon), cmake (the
# CMake drop-in test).
APT_PACKAGES := clang libclang-rt-14-dev valgrind gcc-arm-none-eabi libnewlib-arm-none-eabi \
                qemu-system-arm cppcheck cmake
SCENARIOS := paper_line paper_circle paper_s_curve
# The paper's scenarios with the tuned gains (composite law, gyro, 30 rad/s).
TUNED := paper_line_tuned paper_circle_tuned paper_s_curve_tuned
# Every shipped gains file: verified each (its sampled claim and figures).
GAINS := scenarios/gains_paper.toml scenarios/gains_tuned.toml scenarios/gains_gnss.toml
# The crosscheck compares the laws on the paper's line and circle and checks
# every other shipped design in the configuration it ships in: the tuned
# design with its gyro, bias-estimating observer and wheel limit.
SHIPPED_CHECK := paper_line_tuned paper_circle_tuned

.PHONY: all setup system-packages verify generate check-generated schemas build test lint docs \
        size fuzz bench pil misra crosscheck simulate replay report sweep sweep-tuned sweep-gnss sweep-fine tune clean

all: setup verify generate build crosscheck simulate sweep sweep-tuned sweep-gnss sweep-fine replay pil
	@$(CLI) report --out $(OUT)/report --crosscheck $(OUT)/crosscheck.json --pil $(OUT)/pil.json
	@echo "main job done; report: $(OUT)/report/report.md"

setup: system-packages $(STAMP)

system-packages:
	@missing=""; \
	if command -v dpkg-query >/dev/null; then \
	  for pkg in $(APT_PACKAGES); do \
	    dpkg-query -W -f='$${Status}' $$pkg 2>/dev/null | grep -q "ok installed" || missing="$$missing $$pkg"; \
	  done; \
	fi; \
	if [ -n "$$missing" ]; then \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	    echo "setup: apt-get install$$missing"; \
	    { apt-get update -qq >/dev/null && \
	      DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing >/dev/null; } || \
	    echo "setup: apt-get failed; the checks that need$$missing will say so"; \
	  else \
	    echo "setup: missing$$missing (install them with apt-get as root); continuing"; \
	  fi; \
	fi

$(STAMP): pyproject.toml constraints.txt
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	@$(PY) -m pip install -q --disable-pip-version-check -c constraints.txt -e '.[dev]'
	@touch $@

# The figures the docs quote: each target below writes the key=value lines
# it prints to $(OUT)/figures/TARGET.txt as well (src/wmrslip/figures.py), and
# `make docs` puts them in the pages.
FIGURES = rm -f $(OUT)/figures/$@.txt; export WMRSLIP_FIGURES=$(OUT)/figures/$@.txt;

verify: setup
	@$(FIGURES) for g in $(GAINS); do $(CLI) verify --gains $$g || exit 1; done

generate: setup
	$(CLI) generate --out generated

check-generated: setup
	$(CLI) generate --check generated

# The JSON Schemas of the configuration files (tests check they are current).
schemas: setup
	@for kind in gains scenario tune sweep replay; do $(CLI) schema $$kind > schemas/$$kind.schema.json; done

build: setup
	$(MAKE) -s -C generated

test: setup lint docs
	$(PY) -m pytest -q

lint: setup
	$(VENV)/bin/ruff check src tests docs

# The documentation site into build/site; strict: any warning fails the build
# (not --quiet: mkdocs then drops the warnings before strict counts them).
# Its reference pages, results and figures are made at build time from what
# the targets above wrote under $(OUT) (docs/hooks.py).
docs: setup
	@NO_MKDOCS_2_WARNING=1 WMRSLIP_OUT=$(OUT) $(VENV)/bin/mkdocs build --strict

size: setup
	$(FIGURES) $(CLI) check size

fuzz: setup
	$(CLI) check fuzz

pil: setup
	$(FIGURES) $(CLI) check pil --save $(OUT)/pil.json

misra: setup
	$(CLI) check misra

bench: setup
	$(FIGURES) \
	$(CLI) bench && \
	$(CLI) crlb --label gnss_crlb && \
	$(CLI) crlb --known none --label gnss_crlb_unknown_pose && \
	$(CLI) sweep scenarios/sweep_gnss.toml --no-progress --label gnss --ekf-label ekf && \
	$(CLI) sweep scenarios/sweep_gnss_outages.toml --no-progress --label gnss_outages && \
	$(CLI) sweep scenarios/sweep_gnss_outages_null.toml --no-progress --label gnss_outages_null && \
	$(CLI) sweep scenarios/sweep_gnss_tuned.toml --no-progress --label gnss_tuned && \
	$(CLI) sweep scenarios/sweep_fine.toml --no-progress --label fine --ekf-label fine_ekf && \
	$(CLI) sweep scenarios/sweep_fine_tuned.toml --no-progress --label fine_tuned

crosscheck: setup
	$(CLI) crosscheck --save $(OUT)/crosscheck.json --shipped $(SHIPPED_CHECK)

simulate: setup
	@for s in $(SCENARIOS) $(TUNED); do $(CLI) simulate scenarios/$$s.toml --out $(OUT)/$$s || exit 1; done

# The real logs of data/logs: the Husky (default configuration) and the Jackal.
replay: setup
	$(CLI) replay data/logs/husky_gps_first200s.bag --out $(OUT)/replay_husky \
	  --trace $(OUT)/replay_husky/trace.csv
	$(CLI) replay data/logs/jackal_imu_odom.bag --config scenarios/replay_jackal.toml \
	  --out $(OUT)/replay_jackal

# Monte Carlo around the paper's scenarios (scenarios/sweep_paper.toml), all
# cores; sweep-tuned: the same with the tuned design (the report reads it).
sweep: setup
	$(CLI) sweep scenarios/sweep_paper.toml --out $(OUT)/sweep_paper --no-progress

sweep-tuned: setup
	$(CLI) sweep scenarios/sweep_paper_tuned.toml --out $(OUT)/sweep_paper_tuned --no-progress

# The GNSS design and the EKF-fed law on the same draws (the report reads it).
sweep-gnss: setup
	$(CLI) sweep scenarios/sweep_gnss.toml --out $(OUT)/sweep_gnss --no-progress

# The tuned design's own sensors with noise: the design for them (gains_fine.toml)
# and the EKF on the same draws.
sweep-fine: setup
	$(CLI) sweep scenarios/sweep_fine.toml --out $(OUT)/sweep_fine --no-progress

# The shipped tuning spec end to end: the study (resumes if interrupted), the
# tuned gains, the regenerated C, verify, crosscheck, before/after table.
# The shipped gains come from one uninterrupted run. An interrupted study
# resumes with its sampler started afresh (Optuna keeps trials, not the
# sampler's random state), so its later trials differ from those.
tune: setup
	$(CLI) tune scenarios/tune_paper.toml --out $(OUT)/tune/gains_tuned \
	  --gains-out $(OUT)/tune/gains_tuned/gains.toml --generate $(OUT)/tuned

report: setup
	$(CLI) report --out $(OUT)/report $(if $(wildcard $(OUT)/pil.json),--pil $(OUT)/pil.json)

clean:
	rm -rf $(OUT) build .pytest_cache

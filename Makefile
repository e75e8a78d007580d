# Two commands for a fresh machine: `make demo` and `make test`.
# Both create .venv on first use. torch is installed first, pinned to the CPU
# build 2.13.0 that this machine keeps on disk, so no CUDA build is downloaded.
# The 'video' extra (PyAV) renders the report's clips; rendering also needs an OpenGL
# backend (EGL or OSMesa, docs/videos.md); everything else runs without either.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
# LeRobot 0.4.4's own reader, in a venv of its own (its pins clash with ours), for the
# dataset compatibility test; see tests/datasets/lerobot-requirements.txt.
LEROBOT_VENV  := .venv-lerobot
LEROBOT_STAMP := $(LEROBOT_VENV)/.installed
# LeRobot 0.4.4's own ACTPolicy for the "LeRobot ACT" baseline (issue 18) and LeRobot's own tools with
# our plugins (issue 27, docs/lerobot.md): a venv that sees .venv's packages and adds LeRobot's
# (tests/policies/lerobot-act-requirements.txt, tests/lerobot/lerobot-tools-requirements.txt), the
# torchvision stand-in and the plugin distributions of lerobot_plugins/. make test builds it.
LEROBOT_ACT_VENV  := .venv-lerobot-act
LEROBOT_ACT_STAMP := $(LEROBOT_ACT_VENV)/.installed

.PHONY: venv demo test lint bench clean lerobot-act

venv: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -e '.[dev,ray,video]'
	touch $(STAMP)

$(LEROBOT_STAMP): tests/datasets/lerobot-requirements.txt
	$(PYTHON) -m venv $(LEROBOT_VENV)
	$(LEROBOT_VENV)/bin/pip install -q torch==2.13.0
	$(LEROBOT_VENV)/bin/pip install -q --no-deps -r tests/datasets/lerobot-requirements.txt
	touch $(LEROBOT_STAMP)

lerobot-act: $(LEROBOT_ACT_STAMP)

$(LEROBOT_ACT_STAMP): $(STAMP) tests/policies/lerobot-act-requirements.txt tests/lerobot/lerobot-tools-requirements.txt
	$(PYTHON) -m venv $(LEROBOT_ACT_VENV)
	$(BIN)/python -c "import sysconfig; print(sysconfig.get_paths()['purelib'])" > \
		$$($(LEROBOT_ACT_VENV)/bin/python -c "import sysconfig; print(sysconfig.get_paths()['purelib'])")/_main_venv.pth
	echo "$(CURDIR)/tests/policies/lerobot_act_standins" > \
		$$($(LEROBOT_ACT_VENV)/bin/python -c "import sysconfig; print(sysconfig.get_paths()['purelib'])")/_torchvision_standin.pth
	$(LEROBOT_ACT_VENV)/bin/pip install -q --no-deps -r tests/policies/lerobot-act-requirements.txt \
		-r tests/lerobot/lerobot-tools-requirements.txt
	$(LEROBOT_ACT_VENV)/bin/pip install -q --no-deps --no-build-isolation -e lerobot_plugins/lerobot_robot_touch \
		-e lerobot_plugins/lerobot_teleoperator_touch -e lerobot_plugins/lerobot_policy_bilateral
	touch $(LEROBOT_ACT_STAMP)

demo: $(STAMP)
	$(BIN)/bilateral-il reproduce --preset quick --out runs/demo

# The tests on both cores (pytest-xdist), then, on their own, those that run the 1 kHz tick in
# real time or start Ray (marked serial in tests/conftest.py): nothing competes with a
# real-time thread for a core.
test: $(STAMP) $(LEROBOT_STAMP) $(LEROBOT_ACT_STAMP)
	$(BIN)/pytest -n 2 -m "not serial"
	$(BIN)/pytest -m serial

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

bench: $(STAMP)
	$(BIN)/python benchmarks/sim_speed.py

clean:
	rm -rf $(VENV) $(LEROBOT_VENV) $(LEROBOT_ACT_VENV) build *.egg-info

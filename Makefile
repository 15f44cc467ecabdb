# The course's two entry points (see README.md):
#   make course   set up .venv and open JupyterLab on notebooks/
#   make test     set up .venv, type-check rlcourse/ (mypy) and run the whole test suite
#                 (quick mode, as CI does)

PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

# Any pip install that resolves flappy-bird-gymnasium's requirements puts pygame back over
# pygame-ce; this ends every install with pygame-ce alone, and checks it.
define PYGAME_CE
$(BIN)/python -m pip uninstall --quiet --yes pygame
	$(BIN)/python -m pip install --quiet --force-reinstall --no-deps pygame-ce
	$(BIN)/python -c "import pygame; assert pygame.IS_CE, 'pygame, not pygame-ce'; print('pygame-ce', pygame.version.ver)"
endef

.PHONY: setup course test notebooks release benchmark lint clean

setup: $(STAMP)

# torch 2.13.0 (CPU) goes in first, so that nothing pulls a multi-GB CUDA build. highway-env
# wants pygame-ce and flappy-bird-gymnasium wants pygame; both install the module `pygame`,
# so the install ends by removing pygame and putting pygame-ce's files back.
$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet torch==2.13.0
	$(BIN)/python -m pip install --quiet -e ".[dev,distributed]"
	$(PYGAME_CE)
	$(BIN)/python -c "import torch; print('torch', torch.__version__)"
	touch $(STAMP)

# Jupyter refuses to run as root unless told to (containers and CI machines run as root).
course: setup
	$(BIN)/jupyter lab notebooks/ $$([ "$$(id -u)" = 0 ] && echo --allow-root)

# One pytest worker per core; --dist loadfile keeps each file on one worker, so that a
# notebook's cells run in order in one kernel.
test: setup
	$(BIN)/python -m mypy
	RLCOURSE_QUICK=1 MPLBACKEND=Agg $(BIN)/python -m pytest --nbval-lax -q --durations=25 \
		-n auto --dist loadfile

# Re-execute the lecture notebooks in full mode (outputs are committed).
notebooks: setup
	$(BIN)/python -m rlcourse.tools.execute_notebooks notebooks/*.ipynb

# Regenerate exercises/ from solutions/.
release: setup
	$(BIN)/rlcourse release

benchmark: setup
	$(BIN)/python benchmarks/reinforce_cartpole.py
	$(BIN)/python benchmarks/replay_memory.py
	$(BIN)/python benchmarks/grading_sandbox.py
	$(BIN)/pip install -q -e ".[benchmark]"
	$(PYGAME_CE)
	$(BIN)/python benchmarks/dqn_vs_sb3.py
	$(BIN)/python benchmarks/a2c_vs_sb3.py
	$(BIN)/python benchmarks/ppo_vs_sb3.py
	$(BIN)/python benchmarks/td3_vs_sb3.py
	$(BIN)/python benchmarks/racetrack_speed.py
	$(BIN)/python benchmarks/ddpg_speed.py

lint: setup
	$(BIN)/ruff check rlcourse tests benchmarks notebooks solutions
	$(BIN)/python -m mypy

clean:
	rm -rf $(VENV) runs .pytest_cache

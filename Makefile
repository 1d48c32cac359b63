# Two commands do all the set-up on a fresh machine: `make demo` and `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-slow lint bench clean

$(STAMP): requirements.lock pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --no-deps -r requirements.lock  # the lock is complete
	$(BIN)/python -m pip install -q --no-deps -e .
	touch $(STAMP)

# The main job on the default machine: simulate the seed's sine (paths/velocity plot), reproduce the
# seed's figures, train SAC briefly and evaluate it against the sines and the trajectory optimum.
demo: $(STAMP)
	$(BIN)/worm-sim --machine seed --waveform sine --freq 500 --cycles 20 --plot out/demo/sine_500hz.png \
		--trace out/demo/sine_500hz.csv --overwrite
	$(BIN)/worm-sim paper --out out/demo/paper --overwrite
	$(BIN)/worm-train --algo sac --machine seed --timesteps 8000 --seed 0 --out out/demo/sac --eval-freq 0 --overwrite
	$(BIN)/worm-eval --policy out/demo/sac --episodes 2 --seed 0 --trajopt-budget 3200 --no-robustness \
		--results out/demo/sac/eval.json --plot out/demo/sac/eval.png --export-waveform out/demo/sac/waveform.csv --overwrite

# The README's test command: lint plus every test not marked slow (measured from a fresh clone on 2 cores:
# about 7.5 min, of which 1.5-2 min is the install; session 20).
test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -n 2 -q -m "not slow"

# The slow checks (end-to-end identification per effect, longer fidelity runs); CI runs them too.
test-slow: $(STAMP)
	$(BIN)/python -m pytest -n 2 -q -m slow || [ $$? -eq 5 ]  # 5: no slow test collected

lint: $(STAMP)
	$(BIN)/ruff check .

bench: $(STAMP)
	$(BIN)/worm-bench --json

# The virtual environment only: runs/ and out/ hold the user's work (trained runs, designs, reports).
clean:
	rm -rf $(VENV)

# Two commands for a fresh machine:  `make demo` (the main job) and `make test` (the suite).
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
TEST_STAMP := $(VENV)/.installed-test

.PHONY: demo test install docs clean

$(STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check -c constraints.txt -e '.[test]'
	touch $(STAMP)

# the suite also runs the Ray executor on a local head node, reads TensorBoard files back, builds the
# documentation site strictly and executes the tutorial notebook
$(TEST_STAMP): $(STAMP)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check -c constraints.txt -e '.[test,ray,tensorboard,docs]'
	touch $(TEST_STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/mdann reproduce table2 --preset quick --out results/quick

test: $(TEST_STAMP)
	$(BIN)/python -m pytest -q -n 2 --dist loadfile

docs: $(TEST_STAMP)
	$(BIN)/python -m mkdocs build --strict

clean:
	rm -rf $(VENV) data results/quick results/smoke build src/*.egg-info

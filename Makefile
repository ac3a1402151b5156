# The two set-up commands of the README:
#   make run    the main job: a full recorded scenario on embedded defaults
#   make test   the whole test suite, lint included
# Both create .venv and install the package with its pinned dependencies on first use.

PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run test bench mutate clean

# The set-up also builds the default compiled kernels (make run's laws, the shipped ensembles':
# kite_ros/prebuild.py), once, rather than at a user's first run; any other kernel is built
# at its first use.
$(STAMP): setup.py pyproject.toml package.xml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[test]'
	$(BIN)/python -m kite_ros.prebuild
	touch $(STAMP)

run: $(STAMP)
	$(BIN)/kite-scenario

# The network-namespace tests (test_multihost, test_secure) drop packets with nftables (tc netem
# is not in this kernel): installed here where it is missing and apt-get can (root); elsewhere
# those tests skip, and under CI=true they fail.
test: $(STAMP)
	@if ! command -v nft >/dev/null && [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
		apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq nftables; fi
	$(BIN)/ruff check kite_ros test bench
	$(BIN)/mypy
	$(BIN)/pytest -q --durations=25

bench: $(STAMP)
	for script in bench/bench_*.py; do echo "== $$script"; $(BIN)/python $$script || exit 1; done

# Mutation testing of the pure modules against the pure tests ([tool.mutmut] in pyproject.toml);
# slow (hours on two cores), so not part of `make test`. Results: mutmut results / browse.
# All the pure modules' mutants, or one module's: make mutate MUTANTS='kite_ros.actuator.*'
# The scalar kernels run as Python (KITE_ROS_SCALAR=python): a model mutant traces anew, and in C
# each of its kernels would cost a gcc run (kite_ros.scalar_c); the C is checked against them.
mutate: $(STAMP)
	$(BIN)/pip install --quiet -e '.[mutate]'
	KITE_ROS_SCALAR=python nice -n 10 $(BIN)/mutmut run --max-children 1 $(MUTANTS)
	$(BIN)/mutmut results

# model/ (or control/'s unscored files, control/batch.py, recording/, wind.py, lockstep.py,
# control/nmpc.py) against its own fast selection ([tool.mutmut-model], [tool.mutmut-control],
# …, [tool.mutmut-nmpc] in pyproject.toml), in its own mutmut state: a copy of the tree in
# mutants/model/ (mutants/control/, …) whose pyproject.toml has that table as [tool.mutmut], so
# the main run's recorded results stay. One module's mutants:
# make mutate-model MUTANTS='kite_ros.model.dynamics.*'; results: cd mutants/model && mutmut results
MUTATE_STATES := mutate-model mutate-control mutate-batch mutate-recording mutate-wind mutate-lockstep \
	mutate-nmpc
$(MUTATE_STATES): mutate-%: mutants-copy-%
	cd mutants/$* && KITE_ROS_SCALAR=python nice -n 19 $(CURDIR)/$(BIN)/mutmut run --max-children 1 $(MUTANTS)
	cd mutants/$* && $(CURDIR)/$(BIN)/mutmut results

# The re-check loop (bench/mutants_recheck.py): mutmut's mutant generation alone, then each
# mutant in a child forked from one process that collected TESTS, a time-out counted as killed:
# make recheck-recording MUTANTS='kite_ros.recording.bag.*' TESTS='test/test_recording.py'
# Verdicts: mutants/recording/recheck.tsv.
RECHECK_STATES := $(patsubst mutate-%,recheck-%,$(MUTATE_STATES))
# Here, not on the first .PHONY line: make expands a prerequisite list as it reads it, and
# MUTATE_STATES was still empty there.
.PHONY: $(MUTATE_STATES) $(RECHECK_STATES)
$(RECHECK_STATES): recheck-%: mutants-copy-%
	cd mutants/$* && nice -n 19 $(CURDIR)/$(BIN)/python $(CURDIR)/bench/mutants_recheck.py generate
	cd mutants/$* && KITE_ROS_SCALAR=python nice -n 19 $(CURDIR)/$(BIN)/python \
		$(CURDIR)/bench/mutants_recheck.py check \
			--out recheck.tsv $(MUTANTS) -- $(TESTS)

mutants-copy-%: $(STAMP)
	$(BIN)/pip install --quiet -e '.[mutate]'
	mkdir -p mutants/$*
	tar -c --exclude=./.venv --exclude=./.git --exclude=./mutants --exclude=__pycache__ \
		--exclude=./bags . | tar -x -C mutants/$*
	sed -i -e 's/^\[tool\.mutmut\]$$/[tool.mutmut-all]/' -e 's/^\[tool\.mutmut-$*\]$$/[tool.mutmut]/' \
		mutants/$*/pyproject.toml

clean:
	rm -rf $(VENV) build *.egg-info mutants

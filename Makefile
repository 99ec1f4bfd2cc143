# The two commands of the README, plus helpers. Each sets up .venv from the pinned requirements itself.
.PHONY: main test bench lint clean

# The main job: the whole loop on the default data, printing the result and where the plots are.
main:
	scripts/venv.sh python -m fdq_experiments.main_job

# The test suite (what CI runs).
test:
	scripts/venv.sh python -m pytest -q

bench:
	scripts/venv.sh --with-d3rlpy python -m benchmarks.run_all

lint:
	scripts/venv.sh ruff check .

clean:
	rm -rf build install log runs .pytest_cache

# The two commands of the README, plus helpers. Each sets up .venv from the pinned requirements itself.
.PHONY: main cell test bench lint clean

# The main job: the whole loop on the default data, printing the result and where the plots are.
main:
	scripts/venv.sh python -m fdq_experiments.main_job

# The cell job: the same loop on the sim arm's cell profile (100 Hz driver, late tracker, split command,
# one bag per episode): bags/cell_lift (collected once if missing) -> inspect, convert, train, deploy.
cell:
	scripts/venv.sh python -m fdq_experiments.cell_job

# The test suite (what CI runs).
test:
	scripts/venv.sh --with-minari --with-lerobot python -m pytest -q

bench:
	scripts/venv.sh --with-d3rlpy python -m benchmarks.run_all

lint:
	scripts/venv.sh ruff check .

clean:
	rm -rf build install log runs .pytest_cache

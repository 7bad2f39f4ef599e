# Shortcuts for developers; each target is one script or tool call.
.PHONY: test run demo lint format bench quality e2e

test:  ## set up .venv and run every check (what CI runs)
	bash scripts/test.sh

run:  ## the main job: shipped model + filter on the shipped RGB sample
	bash scripts/run.sh

demo:  ## run the filter on the shipped sample mask
	bash scripts/demo.sh

lint:  ## formatting and lints only
	cargo fmt --check
	cargo clippy --all-targets -- -D warnings
	.venv/bin/ruff check python tests benches scripts training

format:  ## apply cargo fmt and ruff format
	cargo fmt
	.venv/bin/ruff format python tests benches scripts training

bench:  ## criterion benchmarks of the Rust kernels
	cargo bench --bench kernels

quality:  ## filter quality against instance ground truth (both overlap rules)
	.venv/bin/python benches/quality.py

e2e:  ## end-to-end latency of the networks + filter at 1280x720
	.venv/bin/python benches/e2e.py

# Shortcuts for developers; each target is one script or tool call.
.PHONY: test demo lint format bench

test:  ## set up .venv and run every check (what CI runs)
	bash scripts/test.sh

demo:  ## run the filter on the shipped sample mask
	bash scripts/demo.sh

lint:  ## formatting and lints only
	cargo fmt --check
	cargo clippy --all-targets -- -D warnings
	.venv/bin/ruff check python tests benches scripts

format:  ## apply cargo fmt and ruff format
	cargo fmt
	.venv/bin/ruff format python tests benches scripts

bench:  ## criterion benchmarks of the Rust kernels
	cargo bench --bench kernels

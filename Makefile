# Two commands for a newcomer: `make demo` (install + depth on the generated example clip) and `make test`.
VENV := .venv/bin
PYTEST_ARGS ?= -n 2 --durations=15

.PHONY: setup demo test bench clean

setup:
	bash scripts/setup.sh

examples/demo.mp4: | setup
	$(VENV)/python examples/make_demo.py --out examples/demo.mp4

demo: setup examples/demo.mp4
	$(VENV)/mcfx depth examples/demo.mp4 -o examples/out/demo.mcfx --export png16,exr,preview
	@echo "depth maps in examples/out/demo.mcfx/depth/, preview: examples/out/demo.mcfx/depth.mp4"

test: setup
	$(VENV)/python -m pytest $(PYTEST_ARGS)

bench: setup
	$(VENV)/python benchmarks/run_all.py

clean:
	rm -rf examples/out tests/.cache

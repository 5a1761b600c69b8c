.PHONY: check test lint demo bench

check: lint test          ## what CI runs after installing
lint:
	ruff check src tests scripts
	lint-imports
	ruff format --check src tests scripts
test:
	python -m pytest
demo:
	cadgrasp demo
bench:
	cadgrasp bench eval --trials 100
	cadgrasp bench eval --trials 100 --mode strict

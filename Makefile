# The same two commands as ./demo and ./test, for those who type make.
.PHONY: demo test setup
demo:
	./demo
test:
	./test
setup:
	scripts/setup.sh test

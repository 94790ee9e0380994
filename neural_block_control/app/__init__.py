"""The application: the `nbc` command line, the in-process loop, the multi-process runner and
its monitor, comparisons and output writers. It composes the layers below it."""

"""What every layer uses: the user-error type (:mod:`cosim.common.errors`), output files written
atomically (:mod:`cosim.common.atomic`) and registries of named components that scenarios can name,
built-in or ``"module:attr"`` (:mod:`cosim.common.registry`). Imports nothing else of cosim."""

"""
Alias of ``python -m sb3_vbppe.zoo`` (:mod:`sb3_vbppe.zoo`), kept for the commands recorded before the zoo runner
moved into the package: ``python -m benchmarks.zoo [train|enjoy] <rl_zoo3 arguments>`` does the same.
"""

from sb3_vbppe.zoo import ZOO_ALGOS, main, register

__all__ = ["ZOO_ALGOS", "main", "register"]

if __name__ == "__main__":
    main()

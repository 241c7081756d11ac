"""``python -m sb3_vbppe.zoo [train|enjoy] <rl_zoo3 arguments>`` (see :mod:`sb3_vbppe.zoo`)."""

from sb3_vbppe.zoo import main

if __name__ == "__main__":
    main()

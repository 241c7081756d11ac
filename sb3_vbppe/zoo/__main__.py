"""``python -m sb3_vbppe.zoo [<command>] <rl_zoo3 arguments>``, the commands of :data:`sb3_vbppe.zoo.COMMANDS`."""

from sb3_vbppe.zoo import main

if __name__ == "__main__":
    main()

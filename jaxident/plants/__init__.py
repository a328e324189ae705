"""The plants: `analytic` (the paper's kinetostatic model), `mjx` (two 7-DOF arms in MJX).

`base.Plant` is the protocol both satisfy; `factory.make_plant` builds one by name.
"""

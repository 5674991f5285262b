"""The paper's applications (motion capture, gesture recognition, face tracking) as task graphs.

Installed as ``cellsim.apps``. Each application lives in its own subpackage once it exists; the runtime's
own graphs are in :mod:`cellsim.examples`.
"""

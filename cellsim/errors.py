"""Every error cellsim raises on purpose: one place, so the CLI can print any of them as one line."""
from __future__ import annotations


class CellsimError(Exception):
    """Base class: a user-facing error whose message names what failed and where."""


class MachineFileError(CellsimError):
    """A machine description is malformed: the message names the file, the key and the value."""


class PlanError(CellsimError):
    """A DMA plan or local-store layout breaks a rule of the modelled hardware."""


class DmaAlignmentError(PlanError):
    """A DMA command's address or size breaks the MFC alignment rules."""


class DmaSizeError(PlanError):
    """A DMA command moves more (or fewer) bytes than the MFC allows."""


class DmaTagError(PlanError):
    """A DMA command uses a tag outside the MFC's tag groups."""


class DmaListError(PlanError):
    """A DMA list has too many elements, or an element breaks the rules."""


class DmaRangeError(PlanError):
    """A DMA command reaches outside its main-memory region or its local-store buffer."""


class LocalStoreOverflow(PlanError):
    """A task's buffers plus the reserved code/stack do not fit the local store."""


class GraphError(CellsimError):
    """A task graph is malformed (a cycle, an unknown dependency, a region written twice at once)."""


class KernelError(CellsimError):
    """An OpenCL kernel failed to build or to run; the message names the kernel file."""


class OutputError(CellsimError):
    """An output file cannot be written (not a regular file, a read-only folder, a full disk); nothing
    already there is changed."""


class InputError(CellsimError):
    """A command-line value or an input file is out of range or unreadable: the message names the flag or
    the file, the value and the limit."""

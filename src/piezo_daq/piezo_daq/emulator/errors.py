"""DAQmx status codes as the emulator raises them, and their descriptions (what ``GetErrorString`` answers).

A :class:`DaqmxStatus` travels to the client the way NI's gRPC Device Server sends a DAQmx error:
gRPC status ``UNKNOWN`` with the description in the details and trailing metadata ``ni-error``
(the code), plus ``ni-samps-per-chan-read`` / ``ni-samps-per-chan-written`` on reads and writes;
``nidaqmx`` turns that into a ``DaqError`` (``DaqReadError``/``DaqWriteError``) with the same code.
"""

from __future__ import annotations

from nidaqmx.error_codes import DAQmxErrors

__all__ = ["ClientGone", "DaqmxStatus", "error_string"]

_MESSAGES: dict[int, str] = {
    DAQmxErrors.GEN_STOPPED_TO_PREVENT_REGEN_OF_OLD_SAMPLES: (
        "Generation was stopped to prevent the regeneration of old samples. Your application was unable to write "
        "samples to the background buffer fast enough to prevent old samples from being regenerated. Increase the "
        "buffer size, write more samples per write, write more often or reduce the sample rate."
    ),
    DAQmxErrors.SAMPLES_NOT_YET_AVAILABLE: (
        "Some or all of the samples requested have not yet been acquired. To wait for the samples to become "
        "available use a longer read timeout or read later in your program."
    ),
    DAQmxErrors.SAMPLES_NO_LONGER_AVAILABLE: (
        "The application is not able to keep up with the hardware acquisition. Increasing the buffer size, reading "
        "the data more frequently, or specifying a fixed number of samples to read instead of reading all available "
        "samples might correct the problem."
    ),
    DAQmxErrors.SAMPLES_CAN_NOT_YET_BE_WRITTEN: (
        "Some or all of the samples to write could not be written to the buffer yet. More space will free up as "
        "samples currently in the buffer are generated."
    ),
    DAQmxErrors.INVALID_DEVICE_ID: "Device identifier is invalid.",
    DAQmxErrors.PHYSICAL_CHAN_DOES_NOT_EXIST: (
        "Physical channel specified does not exist on this device. Refer to the documentation for channels "
        "available on this device."
    ),
    DAQmxErrors.INVALID_TASK: "Task specified is invalid or does not exist.",
    DAQmxErrors.DUPLICATE_TASK: "Task cannot be created because a task with this name already exists.",
    DAQmxErrors.OUTPUT_BUFFER_EMPTY: (
        "Generation cannot be started because the output buffer is empty. Write data before starting a buffered "
        "generation."
    ),
    DAQmxErrors.INVALID_AO_DATA_WRITE: "Attempted writing analog data that is too large or too small.",
    DAQmxErrors.PAL_RESOURCE_RESERVED: (
        "The specified resource is reserved. The operation could not be completed as specified."
    ),
    DAQmxErrors.INVALID_ATTRIBUTE_VALUE: "Requested value is not a supported value for this property.",
    DAQmxErrors.ATTRIBUTE_NOT_SUPPORTED_IN_TASK_CONTEXT: (
        "Specified property is not supported by the device or is not applicable to the task."
    ),
    DAQmxErrors.CAN_NOT_PERFORM_OP_WHILE_TASK_RUNNING: (
        "The specified operation cannot be performed while the task is running."
    ),
    DAQmxErrors.READ_BUFFER_TOO_SMALL: "Buffer is too small to fit read data.",
    DAQmxErrors.WRITE_NUM_CHANS_MISMATCH: (
        "Write cannot be performed, because the number of channels in the data does not match the number of "
        "channels in the task."
    ),
    DAQmxErrors.READ_NO_INPUT_CHANS_IN_TASK: (
        "Read cannot be performed because this task does not contain any input channels."
    ),
    DAQmxErrors.WRITE_NO_OUTPUT_CHANS_IN_TASK: (
        "Write cannot be performed because this task does not contain any output channels."
    ),
    DAQmxErrors.MULTI_CHAN_TYPES_IN_TASK: "Task contains channels of different types; this is not supported.",
    DAQmxErrors.INVALID_ROUTING_SOURCE_TERMINAL_NAME_ROUTING: (
        "Source terminal to be routed could not be found on the device."
    ),
    DAQmxErrors.WAIT_UNTIL_DONE_DOES_NOT_INDICATE_DONE: (
        "Wait Until Done did not indicate that the task was done within the specified timeout."
    ),
    DAQmxErrors.PRPTY_GET_SPECD_ACTIVE_CHAN_FAILED_DUE_TO_DIFFT_VALS: (
        "The property has different values for the channels specified; query one channel at a time."
    ),
    DAQmxErrors.OUTPUT_FIFO_UNDERFLOW_2: (
        "Onboard device memory underflow. Because of system and/or bus-bandwidth limitations, the driver could not "
        "write data to the device fast enough to keep up with the device output rate."
    ),
    DAQmxErrors.SAMPLES_WILL_NEVER_BE_GENERATED: (
        "Samples cannot be written because the generation is finished."
    ),
}


def error_string(code: int) -> str:
    """Description of a DAQmx status code (what ``GetErrorString`` answers)."""
    if code in _MESSAGES:
        return _MESSAGES[code]
    try:
        name = DAQmxErrors(code).name
    except ValueError:
        return ""
    return name.replace("_", " ").capitalize() + "."


class DaqmxStatus(Exception):
    """A DAQmx error raised inside the emulator; sent to the client as NI's server sends it.

    Parameters
    ----------
    code : int
        DAQmx status code (negative: error).
    detail : str
        Extra lines of the description (property, requested value, channel ...).
    samps_read, samps_written : int, optional
        Samples per channel read / written before the error (trailing metadata of reads / writes).
    task_name : str
        The task, appended to the description as DAQmx does.

    """

    def __init__(self, code: int, detail: str = "", *, samps_read: int | None = None,
                 samps_written: int | None = None, task_name: str = ""):
        self.code = int(code)
        self.detail = detail
        self.samps_read = samps_read
        self.samps_written = samps_written
        self.task_name = task_name
        super().__init__(self.description())

    def description(self) -> str:
        parts = [error_string(self.code), self.detail, f"Task Name: {self.task_name}" if self.task_name else "",
                 f"Status Code: {self.code}"]
        return "\n\n".join(p for p in parts if p)

    def with_counts(self, *, samps_read: int | None = None, samps_written: int | None = None) -> DaqmxStatus:
        """The same error with the sample counts of the call that reports it."""
        return DaqmxStatus(self.code, self.detail, samps_read=samps_read, samps_written=samps_written,
                           task_name=self.task_name)


class ClientGone(Exception):
    """The client cancelled a call (or its connection dropped) while the call waited on the device."""

"""Uploads refused when they start, not after viser has buffered them.

What viser (1.1) offers: the browser sends `FileTransferStartUpload` (file name, declared
`size_bytes`, `part_count`) and then every 512 KB part without waiting for an answer; the
server buffers the parts in memory and calls the upload callback only once the whole file
has arrived. Nothing in its API runs before that. So this gate takes over the start message
for one browser's GUI: an upload larger than its button's bound, or from a browser that may
not change the session (another holds control), gets no transfer state, and viser then drops
each part as it arrives (a part of an unknown transfer is ignored): the bytes still cross the
network (the browser cannot be told to stop) but none is kept. A part that would take a
transfer past its declared size is dropped with the transfer (a client that lies about it).
"""

from __future__ import annotations

import weakref

from viser import _messages


# a browser's GUI -> [the host that checks its uploads]; kept here, not on viser's object
_HOSTS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def install_upload_gate(host) -> None:
    """Check every upload to this browser's GUI at its start (`host`: app.panel_host.PanelHost)."""
    gui = host.client.gui
    holder = _HOSTS.get(gui)
    if holder is not None:  # a GUI rebuilt for a new subject: the new host checks
        holder[0] = host
        return
    current = _HOSTS[gui] = [host]
    iface = gui._websock_interface
    start, part = gui._handle_file_transfer_start, gui._handle_file_transfer_part
    iface.unregister_handler(_messages.FileTransferStartUpload, start)
    iface.unregister_handler(_messages.FileTransferPart, part)

    def gated_start(client_id, message) -> None:
        reason = current[0].upload_refusal(message.source_component_uuid, int(message.size_bytes))
        if reason is not None:
            current[0].notify("Upload refused", reason, color="red")
            return
        start(client_id, message)

    def bounded_part(client_id, message) -> None:
        state = gui._current_file_upload_states.get(message.transfer_uuid)
        if state is not None and state["transferred_bytes"] + len(message.content) > state["total_bytes"]:
            gui._current_file_upload_states.pop(message.transfer_uuid, None)
            current[0].notify("Upload refused", "the upload sent more bytes than it announced; choose the file again", color="red")
            return
        part(client_id, message)

    iface.register_handler(_messages.FileTransferStartUpload, gated_start)
    iface.register_handler(_messages.FileTransferPart, bounded_part)

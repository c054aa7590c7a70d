"""Thumbnails for the panel: the colour views of the running job (shown while the core works)
and a turntable picture of the last result.

The images are copied (at most `THUMBNAILS` of them) into the extension's user folder, because
the job's own views are removed as soon as the core has read them, and loaded into one
`bpy.utils.previews` collection, which the panel draws with `template_icon`."""

import os
import shutil

import bpy
import bpy.utils.previews

from . import preferences

THUMBNAILS = 6  # views shown in the panel (the first ones: the standard six)
_collection = {"previews": None, "views": [], "result": None}


def _previews():
    if _collection["previews"] is None:
        _collection["previews"] = bpy.utils.previews.new()
    return _collection["previews"]


def show_views(views_dir, transforms):
    """Show the colour views of the view set in `views_dir` (its `transforms` dict) as the
    current job's thumbnails; returns the copied paths."""
    folder = preferences.user_folder("previews")
    clear()
    paths = []
    for index, frame in enumerate(transforms["frames"][:THUMBNAILS]):
        path = os.path.join(folder, f"view_{index:02d}.png")
        shutil.copyfile(os.path.join(views_dir, frame["file_path"]), path)
        paths.append(path)
    previews = _previews()
    _collection["views"] = [previews.load(os.path.basename(path), path, 'IMAGE').icon_id
                            for path in paths]
    return paths


def view_icons():
    """Icon ids of the current thumbnails (empty before the first render)."""
    return list(_collection["views"])


def show_result(path):
    """Show the picture at `path` as the last result's preview; returns its icon id."""
    previews = _previews()
    if "result" in previews:
        del previews["result"]
    _collection["result"] = previews.load("result", path, 'IMAGE').icon_id
    return _collection["result"]


def result_icon():
    """Icon id of the last result's picture, or None."""
    return _collection["result"]


def clear():
    """Forget the thumbnails of the views (the result's picture stays until the next one)."""
    previews = _collection["previews"]
    if previews is not None:
        for key in [key for key in previews.keys() if key != "result"]:
            del previews[key]
    _collection["views"] = []


def unregister():
    if _collection["previews"] is not None:
        bpy.utils.previews.remove(_collection["previews"])
    _collection.update(previews=None, views=[], result=None)

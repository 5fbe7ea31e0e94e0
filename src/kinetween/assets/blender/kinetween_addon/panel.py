"""The sidebar panel of the 3D View and the Dope Sheet (tab kinetween) and its Bone mapping sub-panel (an override
of the mapping the server detects: empty unless filled)."""

import bpy


# --- the panel -------------------------------------------------------------------------------------------------

class _Panel:
    bl_region_type = "UI"
    bl_category = "kinetween"

    @classmethod
    def poll(cls, context):
        return context.active_object is not None and context.active_object.type == "ARMATURE"


def _wrap(text: str, width: int) -> list:
    lines, line = [], ""
    for word in text.split():
        if line and len(line) + 1 + len(word) > width:
            lines.append(line)
            line = word
        else:
            line = f"{line} {word}" if line else word
    return lines + [line] if line else lines


def _draw_main(layout, context):
    s = context.scene.kinetween
    col = layout.column(align=True)
    row = col.row(align=True)
    row.prop(s, "address", text="")
    row.operator("kinetween.connect", text="", icon="URL")
    for line in _wrap(s.status, 30)[:4]:
        col.label(text=line)
    col = layout.column(align=True)
    col.prop(s, "samples")
    col.prop(s, "seed")
    col.prop(s, "steps")
    col.prop(s, "variety")
    layout.prop(s, "key_source", text="Keys")
    layout.prop(s, "use_key_range")
    if not s.use_key_range:
        row = layout.row(align=True)
        row.prop(s, "frame_start")
        row.prop(s, "frame_end")
    layout.prop(s, "scale")
    col = layout.column(align=True)
    col.scale_y = 1.3
    col.operator("kinetween.inbetween", icon="IPO_BEZIER")
    col.operator("kinetween.another_variant", icon="FILE_REFRESH")
    col = layout.column(align=True)
    col.prop(s, "transition")
    col.operator("kinetween.stitch", icon="NLA")


def _draw_mapping(layout, context):
    obj = context.active_object
    row = layout.row(align=True)
    row.operator("kinetween.map_bones", icon="BONE_DATA")
    row.operator("kinetween.clear_bones", text="", icon="X")
    if not len(obj.data.kinetween_bones):
        layout.label(text="Empty: the server maps the bones")
        layout.label(text="from their names")
    col = layout.column(align=True)
    for entry in obj.data.kinetween_bones:
        if "," in entry.bone:  # several bones on one joint: typed as a list
            col.prop(entry, "bone", text=entry.joint)
        else:
            col.prop_search(entry, "bone", obj.data, "bones", text=entry.joint)


def panels():
    out = []
    for space in ("VIEW_3D", "DOPESHEET_EDITOR"):
        main = type(f"KINETWEEN_PT_main_{space.lower()}", (_Panel, bpy.types.Panel), {
            "bl_label": "kinetween", "bl_space_type": space, "draw": lambda self, ctx: _draw_main(self.layout, ctx)})
        mapping = type(f"KINETWEEN_PT_mapping_{space.lower()}", (_Panel, bpy.types.Panel), {
            "bl_label": "Bone mapping", "bl_space_type": space, "bl_parent_id": main.__name__,
            "bl_options": {"DEFAULT_CLOSED"}, "draw": lambda self, ctx: _draw_mapping(self.layout, ctx)})
        out += [main, mapping]
    return out

"""The Rerun replay of a run along the line: layout (:mod:`.blueprint`),
entity catalogue (:mod:`.entities`), what is shown (:mod:`.content`), how it is
drawn (:mod:`.send`) and where it goes (:mod:`.sinks`)."""

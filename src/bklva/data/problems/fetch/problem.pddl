; Three rooms off a hall; the cup is in exactly one of them. The lights of
; the kitchen and the store may be on or off; the office light is off.
(define (problem fetch-cup)
  (:domain fetch)
  (:objects hall kitchen office store lab - room
            cup - item)
  (:init
    (at hall)
    (lab lab)
    (connected hall kitchen) (connected kitchen hall)
    (connected hall office) (connected office hall)
    (connected hall store) (connected store hall)
    (connected hall lab) (connected lab hall)
    (unknown (light-on kitchen))
    (unknown (light-on store))
    (oneof (in cup kitchen) (in cup office) (in cup store)))
  (:goal (delivered cup))
  (:hidden (in cup kitchen) (light-on kitchen))
  (:hidden (in cup office))
  (:hidden (in cup store) (light-on kitchen) (light-on store))
  (:hidden (in cup store)))

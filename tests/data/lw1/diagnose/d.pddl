; One of a machine's parts is faulty; a panel shows one code, and a fixed table (known at the
; start) says which part each code stands for. Written for bklva's tests in LW1's dialect: one
; reading of the panel (a multi-valued observable variable) tells which part is faulty
; through the table, so a run needs two actions (read, replace) however many parts there are.
(define (domain diagnose)
  (:types part code)
  (:predicates (faulty ?p - part) (maps ?c - code ?p - part) (shows ?c - code) (working))

  (:variable fault (forall (?p - part) (faulty ?p)))
  (:obs-variable panel (forall (?c - code) (shows ?c)))

  (:action read-panel
    :sensing (forall (?c - code)
               (model-for panel (shows ?c) (exists (?p - part) (and (faulty ?p) (maps ?c ?p))))))

  (:action replace
    :parameters (?p - part)
    :precondition (faulty ?p)
    :effect (working))
)

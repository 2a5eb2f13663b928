; A lock opens with one code of an ordered list, and takes one attempt only; a probe tells
; whether the code lies below a given one. Written for bklva's tests in LW1's dialect: the
; sensed condition is a formula, not one atom.
(define (domain lock)
  (:types code)
  (:predicates (right ?c - code) (below ?c ?d - code) (is-below) (untried) (open))

  (:variable the-code (forall (?c - code) (right ?c)))
  (:obs-variable probe-result (is-below))

  (:action probe
    :parameters (?c - code)
    :sensing (model-for probe-result (is-below) (exists (?d - code) (and (right ?d) (below ?d ?c))))
             (model-for probe-result (not (is-below))
                        (or (right ?c) (exists (?d - code) (and (right ?d) (below ?c ?d))))))

  (:action try
    :parameters (?c - code)
    :precondition (untried)
    :effect (and (not (untried)) (when (right ?c) (open))))
)

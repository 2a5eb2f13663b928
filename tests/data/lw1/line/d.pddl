; Cells on a line, some of them mines; opening a safe cell tells how many of its neighbours are
; mines (LW1's minesweeper in one dimension). Written for bklva's tests in LW1's dialect: the sensed
; conditions count, and each applies to some cells only (inner or edge).
(define (domain line)
  (:types cell)
  (:predicates (mine ?c - cell) (left ?c ?d - cell) (right ?c ?d - cell) (inner ?c - cell) (edge ?c - cell)
               (done ?c - cell) (zero ?c - cell) (one ?c - cell) (two ?c - cell))
  (:variable (mine-var ?c - cell) (mine ?c))
  (:obs-variable (count ?c - cell) (zero ?c) (one ?c) (two ?c))
  (:var-group (around ?c - cell) (forall (?d - cell) such-that (left ?c ?d) (mine-var ?d)))
  (:action open-inner
    :parameters (?c - cell)
    :precondition (and (inner ?c) (not (mine ?c)) (not (done ?c)))
    :effect (done ?c)
    :sensing
      (model-for (count ?c) (zero ?c)
                 (and (forall (?d - cell) (or (not (left ?c ?d)) (not (mine ?d))))
                      (forall (?d - cell) (or (not (right ?c ?d)) (not (mine ?d))))))
      (model-for (count ?c) (one ?c)
                 (or (and (forall (?d - cell) (or (not (left ?c ?d)) (mine ?d)))
                          (forall (?d - cell) (or (not (right ?c ?d)) (not (mine ?d)))))
                     (and (forall (?d - cell) (or (not (left ?c ?d)) (not (mine ?d))))
                          (forall (?d - cell) (or (not (right ?c ?d)) (mine ?d))))))
      (model-for (count ?c) (two ?c)
                 (and (forall (?d - cell) (or (not (left ?c ?d)) (mine ?d)))
                      (forall (?d - cell) (or (not (right ?c ?d)) (mine ?d))))))
  (:action open-edge
    :parameters (?c - cell)
    :precondition (and (edge ?c) (not (mine ?c)) (not (done ?c)))
    :effect (done ?c)
    :sensing
      (model-for (count ?c) (zero ?c)
                 (and (forall (?d - cell) (or (not (left ?c ?d)) (not (mine ?d))))
                      (forall (?d - cell) (or (not (right ?c ?d)) (not (mine ?d))))))
      (model-for (count ?c) (one ?c)
                 (or (exists (?d - cell) (and (left ?c ?d) (mine ?d)))
                     (exists (?d - cell) (and (right ?c ?d) (mine ?d))))))
  (:action flag
    :parameters (?c - cell)
    :precondition (and (mine ?c) (not (done ?c)))
    :effect (done ?c))
)

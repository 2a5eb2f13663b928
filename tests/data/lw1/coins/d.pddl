; A coin lies in one of a row of cells; the robot sees it when it enters or looks at a cell,
; learns its colour only when holding it, and stores it in the bin of its colour.
; Written for bklva's tests in LW1's dialect (state variables, sensing models).
(define (domain coins)
  (:types cell coin col bin)
  (:predicates
    (adj ?a ?b - cell) (at ?a - cell)
    (coin-at ?k - coin ?a - cell) (holding ?k - coin) (stored ?k - coin)
    (color ?k - coin ?c - col)
    (bin-at ?b - bin ?a - cell) (bin-for ?b - bin ?c - col)
    (seen ?k - coin ?a - cell))

  (:variable robot-pos (forall (?a - cell) (at ?a)))
  (:variable (coin-pos ?k - coin) (holding ?k) (stored ?k) (forall (?a - cell) (coin-at ?k ?a)))
  (:variable (coin-col ?k - coin) (forall (?c - col) (color ?k ?c)))
  (:obs-variable (coin-seen ?k - coin ?a - cell) (seen ?k ?a))

  (:action look
    :parameters (?a - cell)
    :precondition (at ?a)
    :sensing (forall (?k - coin)
               (model-for (coin-seen ?k ?a) (seen ?k ?a) (coin-at ?k ?a))
               ; the negative model as the other values of the coin's position
               (model-for (coin-seen ?k ?a) (not (seen ?k ?a))
                          (or (holding ?k) (stored ?k)
                              (exists (?c - cell) (and (not (= ?c ?a)) (coin-at ?k ?c)))))))

  (:action move
    :parameters (?a ?b - cell)
    :precondition (and (adj ?a ?b) (at ?a))
    :effect (and (not (at ?a)) (at ?b))
    :sensing (forall (?k - coin)
               (:model-for (coin-seen ?k ?b) (seen ?k ?b) (coin-at ?k ?b))
               (:model-for (coin-seen ?k ?b) (not (seen ?k ?b)) (not (coin-at ?k ?b)))))

  (:action pick
    :parameters (?k - coin ?a - cell)
    :precondition (and (at ?a) (coin-at ?k ?a))
    :effect (and (holding ?k) (not (coin-at ?k ?a))))

  (:action check-color
    :parameters (?k - coin)
    :precondition (holding ?k)
    :sensing (:variable (coin-col ?k)))

  (:action store
    :parameters (?k - coin ?c - col ?b - bin ?a - cell)
    :precondition (and (holding ?k) (color ?k ?c) (bin-for ?b ?c) (bin-at ?b ?a) (at ?a))
    :effect (and (stored ?k) (not (holding ?k))))
)

(define (problem line-5-hidden)
  (:hidden (mine c5))
  (:hidden))

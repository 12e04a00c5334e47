# Max-ent IRL with the Laplace approximation (docs/method/irl.md): every key and its default in
# unpred.irl.IRLConfig.

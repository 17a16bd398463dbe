from services.stand_pd.node import main

main()

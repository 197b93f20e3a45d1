"""PEARL (Rakelly et al. 2019) with the paper's context variants, fully jitted."""
